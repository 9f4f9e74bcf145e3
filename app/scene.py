"""The live 3D view: a viser server in the same process, on its own port.

(filled in below)
"""
from __future__ import annotations

import threading
import time

import viser


class ViserPortBusy(RuntimeError):
    pass


class Scene:
    def __init__(self, manager, settings):
        self.manager, self.settings = manager, settings
        self.server: viser.ViserServer | None = None
        self.port: int | None = None
        self._stop = threading.Event()
        self._thread = None

    def start(self) -> None:
        want = self.settings.viser_port
        self.server = viser.ViserServer(host=self.settings.viser_bind, port=want, verbose=False)
        self.port = self.server.get_port()
        if want != 0 and self.port != want:
            self.server.stop()
            raise ViserPortBusy(f"viser port {want} is busy (viser would have used {self.port}); "
                                f"choose another with --viser-port")
        self.server.gui.configure_theme(show_share_button=False)
        self.server.scene.add_grid("/water", width=4000, height=4000, cell_size=50)

    def stop(self) -> None:
        self._stop.set()
        if self.server is not None:
            self.server.stop()

    def info(self) -> dict:
        return {"port": self.port, "clients": len(self.server.get_clients()) if self.server else 0}
