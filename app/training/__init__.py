"""Training: the sessions and their physics process, the real-time loop, the WebSocket protocol, state streaming, session tracks, the viser 3D scene, and the sessions' REST routes."""
