"""The one rule for names (issue 22, item 10): a session's name, an exercise's name, an objective's
label, a marker's or a ship's name, a telemetry stream's name.

A name may hold any printable character but ``<`` and ``>`` (it is shown in pages and in the
debrief), and none of: control characters (Unicode category Cc: C0, DEL, C1), format characters
(Cf: the bidi embeddings, overrides and isolates such as U+202E RIGHT-TO-LEFT OVERRIDE, the
zero-width space, joiners and no-break space U+FEFF, the invisible tag characters U+E0000..),
surrogates (Cs) and the line and paragraph separators (Zl, Zp).  These make a name read
differently from what it is (a right-to-left override turns "exe.txt" round) or hide text.

``Name(max_length)`` is the annotated type every name field uses: ``check_name`` refuses a bad
character with its code point and position, and the field's JSON schema carries
``NAME_PATTERN``, the same rule as a regular expression, so that a schema-valid name is a valid
name (tests/test_app_fuzz.py).
"""
from __future__ import annotations

import sys
import unicodedata
from typing import Annotated

from pydantic import AfterValidator, Field

REFUSED_CATEGORIES = ("Cc", "Cf", "Cs", "Zl", "Zp")
REFUSED_ASCII = "<>"


def refused_ranges() -> list[tuple[int, int]]:
    """The refused code points as (first, last) ranges, from this Python's Unicode database (a scan
    of every code point: 0.7 s, so the result is written out below as ``REFUSED``; a test checks
    that the two agree)."""
    ranges: list[tuple[int, int]] = []
    for cp in range(sys.maxunicode + 1):
        if unicodedata.category(chr(cp)) in REFUSED_CATEGORIES or chr(cp) in REFUSED_ASCII:
            if ranges and ranges[-1][1] == cp - 1:
                ranges[-1] = (ranges[-1][0], cp)
            else:
                ranges.append((cp, cp))
    return ranges


# refused_ranges() of Unicode 14.0 (Python 3.11)
REFUSED = [(0x0000, 0x001F), (0x003C, 0x003C), (0x003E, 0x003E), (0x007F, 0x009F), (0x00AD, 0x00AD),
           (0x0600, 0x0605), (0x061C, 0x061C), (0x06DD, 0x06DD), (0x070F, 0x070F), (0x0890, 0x0891),
           (0x08E2, 0x08E2), (0x180E, 0x180E), (0x200B, 0x200F), (0x2028, 0x202E), (0x2060, 0x2064),
           (0x2066, 0x206F), (0xD800, 0xDFFF), (0xFEFF, 0xFEFF), (0xFFF9, 0xFFFB), (0x110BD, 0x110BD),
           (0x110CD, 0x110CD), (0x13430, 0x13438), (0x1BCA0, 0x1BCA3), (0x1D173, 0x1D17A),
           (0xE0001, 0xE0001), (0xE0020, 0xE007F)]


def _cls_char(cp: int) -> str:
    return f"\\u{cp:04x}" if cp <= 0xFFFF else chr(cp)


# ECMA-262 and Python read \uXXXX alike; characters above U+FFFF are put in as themselves.
NAME_PATTERN = "^[^" + "".join(_cls_char(a) if a == b else f"{_cls_char(a)}-{_cls_char(b)}"
                               for a, b in REFUSED) + "]+$"
_REFUSED_SET = frozenset(cp for a, b in REFUSED for cp in range(a, b + 1))


def check_name(value: str) -> str:
    """``value`` if it is a valid name; else ValueError naming the first bad character and where."""
    for i, ch in enumerate(value):
        if ord(ch) in _REFUSED_SET:
            what = unicodedata.name(ch, "") or {"Cc": "a control character", "Cs": "a surrogate"}.get(
                unicodedata.category(ch), "a format character")
            raise ValueError(f"character U+{ord(ch):04X} ({what}) at position {i} is not allowed in a name: "
                             "no control, format (bidi override, zero-width, tag) or line-separator "
                             "characters, and no < or >")
    return value


def Name(max_length: int, min_length: int = 1):                  # noqa: N802 -- a type
    """The annotated ``str`` of a name field of at most ``max_length`` characters."""
    return Annotated[str, Field(min_length=min_length, max_length=max_length,
                                json_schema_extra={"pattern": NAME_PATTERN}),
                     AfterValidator(check_name)]
