"""GET /api/health: liveness, loop timing (ticks, overruns, lateness p50/p99), counts.  No auth."""
from __future__ import annotations

import os
import time

from fastapi import APIRouter, Query, Request

from ..training.protocol import PROTOCOL_VERSION

router = APIRouter(tags=["health"])


@router.get("/api/health")
def health(request: Request,
           last_s: float = Query(60.0, gt=0.0, le=600.0,
                                 description="percentiles over the ticks of the last last_s seconds")) -> dict:
    st = request.app.state
    loop = st.loop
    scene = st.scene
    return {"status": "ok" if loop.running and loop.error is None else "degraded",
            "version": request.app.version, "protocol": PROTOCOL_VERSION,
            "uptime_s": round(time.time() - st.started, 3),
            "server_nice": os.getpriority(os.PRIO_PROCESS, os.getpid()),
            "sessions": len(st.sessions.sessions),
            "watchers": sum(len(v) for v in st.hub.subscribers.values()),
            "physics_hz": st.settings.physics_hz, "stream_hz": st.settings.stream_hz,
            "loop": {**loop.stats.summary(int(last_s * st.settings.physics_hz)), "running": loop.running,
                     "process_nice": getattr(loop, "nice", None),
                     "process_policy": getattr(loop, "policy", None),
                     "error": repr(loop.error) if loop.error else None},
            "viser": scene.info() if scene else None,
            "exercises": st.exercises.info() if getattr(st, "exercises", None) else None,
            "predictor": st.predictor.info() if getattr(st, "predictor", None) else None}
