"""Keep the tokens out of the logs.

uvicorn's access log (``uvicorn.access``) and its WebSocket lines (``uvicorn.error``:
``"WebSocket /ws/sessions/ID?token=..." [accepted]``) print the request's query string, where the
pages and links carry the role tokens (``?token=``) and the sessions' control tokens
(``?control=``).  ``install()`` adds a filter to those loggers that replaces the values of these
query parameters with ``***`` in the message and its arguments.
"""
from __future__ import annotations

import logging
import re

SECRET_PARAMS = ("token", "control", "control_token")
_PATTERN = re.compile(r"(?i)([?&;](?:%s)=)[^&;#\s\"']*" % "|".join(SECRET_PARAMS))
LOGGERS = ("uvicorn.access", "uvicorn.error", "uvicorn")


def redact(text: str) -> str:
    """``text`` with the values of ?token=, ?control= and ?control_token= replaced by ***."""
    return _PATTERN.sub(r"\1***", text)


class RedactTokens(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: redact(v) if isinstance(v, str) else v for k, v in record.args.items()}
        return True


def install() -> RedactTokens:
    """Add the filter to uvicorn's loggers (after uvicorn configured its logging)."""
    f = RedactTokens()
    for name in LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(x, RedactTokens) for x in logger.filters):
            logger.addFilter(f)
    return f
