"""The "Scenes" tab: scene browser (dropdown, previous/next, rescan), the scene's info card and
its manipulation order. Shows data; the session wires its events."""
from __future__ import annotations

import viser

from .scene_view import SceneViewData
from .text_views import error_markdown

NO_SCENES = "(no scenes)"
PREVIOUS, NEXT, RESCAN = "◀ Previous", "Next ▶", "Rescan"


class ScenesPanel:
    def __init__(self, gui: viser.GuiApi, keys: list[str]) -> None:
        self.dropdown = gui.add_dropdown("Scene", options=keys or [NO_SCENES],
                                         disabled=not keys)
        self.navigation = gui.add_button_group("Browse", (PREVIOUS, NEXT, RESCAN))
        self.info = gui.add_markdown("")
        self.order = gui.add_markdown("")

    def set_keys(self, keys: list[str]) -> None:
        """New list of scenes; call ``select`` afterwards to keep the shown scene selected."""
        self.dropdown.options = keys or [NO_SCENES]
        self.dropdown.disabled = not keys

    def select(self, key: str) -> None:
        self.dropdown.value = key

    def show(self, view: SceneViewData) -> None:
        self.info.content = view.info_markdown
        self.order.content = view.order_markdown

    def show_error(self, key: str, message: str) -> None:
        self.info.content = error_markdown(key, message)
        self.order.content = ""

    def show_empty(self, folder: str) -> None:
        self.info.content = f"**No scenes** in `{folder}`"
        self.order.content = ""
