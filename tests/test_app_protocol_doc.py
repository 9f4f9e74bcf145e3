"""docs/protocol.md names every field the pages use (issue 12, "the protocol doc names the new
fields"), and the state and predictor messages the server sends are those of app/training/protocol.py,
every field of which the doc names."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PAGES = ("trainee.js", "chart.js", "instructor.js", "common.js")
# the one-word fields the pages read (the regex below finds those with an underscore)
WORDS = ("points", "watchers", "role", "detail", "events", "kind", "state", "wind", "overruns", "sessions")


def documented() -> set[str]:
    """The names in `backticks` and the keys of the JSON examples of docs/protocol.md."""
    text = (ROOT / "docs" / "protocol.md").read_text()
    return set(re.findall(r"`([a-z][a-z0-9_]*)`", text)) | set(re.findall(r'"([a-z][a-z0-9_]*)"\s*:', text))


def used_by_pages() -> set[str]:
    names = set()
    for p in PAGES:
        names |= {m.group(1) for m in re.finditer(r"\.([a-z][a-z0-9]*(?:_[a-z0-9]+)+)\b", (ROOT / "static" / p).read_text())}
    return names | set(WORDS)


def test_the_doc_names_every_field_the_pages_use():
    missing = sorted(used_by_pages() - documented())
    assert not missing, f"fields the pages read that docs/protocol.md does not name: {missing}"


def test_state_and_predictor_messages_are_the_models_and_documented():
    from app.training import predictor as P
    from app.training.protocol import PredictorMessage, StateMessage, encode_state, state_dict
    import json
    snap = {"id": "ab12", "tick": 7, "t": 0.14, "x": 20000.0, "y": -5.0, "psi": 0.3, "u": 15.0, "v": -0.5, "r": 0.01,
            "speed": 15.01, "drift": 0.033, "act": (0.1, 0.5, 0.5, 0.0), "cmd": (0.2, 0.6, 0.6, 0.0),
            "wind": (5.0, 1.0), "ack_seq": 3}
    for msg in (state_dict(snap), json.loads(encode_state(snap))):
        StateMessage.model_validate(msg)                   # extra fields are refused
        assert set(msg) == set(StateMessage.model_fields)
    states = np.array([[20000.0 + 10 * k, -5.0, 0.3, 15.0, -0.5, 0.01] for k in range(31)])
    pred = P.message("ab12", 0.14, states)
    PredictorMessage.model_validate(pred)
    assert set(pred) == set(PredictorMessage.model_fields)
    missing = sorted((set(StateMessage.model_fields) | set(PredictorMessage.model_fields) | {"t_ahead_s"}) - documented())
    assert not missing, f"message fields docs/protocol.md does not name: {missing}"
