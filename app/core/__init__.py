"""The shared core of the service: settings, role tokens and auth, the SQLite store, the static pages, health."""
