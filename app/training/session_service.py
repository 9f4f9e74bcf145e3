"""What happens to a session as a whole, in one place for every route and task that does it.

``end_session``: a session ends (deleted by the instructor, or no client for too long): it leaves
the physics and the store, its watchers are told, its recording is closed (it stays in the
store), and a record of it stays in ``app.state.ended`` so that its own control token still reads
its track.csv and its page, reconnecting, learns that it has ended (4404) and makes a new one.
"""
from __future__ import annotations

import time

ENDED_KEEP = 200          # records (and tracks) of ended sessions that are kept


def end_session(app, session_id: str, detail: str) -> dict | None:
    """End a session: it leaves the physics and the store, its watchers are told, its recording is
    closed (it stays in the store); a record of it stays in ``app.state.ended`` (its own control
    token still reads its track.csv), the oldest of them going beyond ENDED_KEEP."""
    st = app.state
    s = st.sessions.remove(session_id)
    if s is None:
        return None
    st.store.delete_session(session_id)
    st.hub.end(session_id, detail)
    st.recordings.end(session_id, detail)
    rec = {"id": s.id, "name": s.name, "model_id": s.model_id, "created_at": s.created_at,
           "x_m": s.x0_m, "y_m": s.y0_m, "initial": {"speed_kn": s.speed_kn, "heading_deg": s.heading_deg},
           "ended_at": time.time(), "reason": detail, "t_s": round(s.t, 6),
           "track_path": f"/api/sessions/{s.id}/track.csv", "control_token": s.control_token}
    st.ended[s.id] = rec
    while len(st.ended) > ENDED_KEEP:
        old = next(iter(st.ended))
        st.ended.pop(old)
    return rec
