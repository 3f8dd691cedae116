"""The workflow controls of the Scenes tab: filter by status, folder progress, next unlabeled.
Shows controls; the session wires their events."""
from __future__ import annotations

import viser

from .workflow import ALL, FILTERS


class WorkflowPanel:
    def __init__(self, gui: viser.GuiApi) -> None:
        self.filter = gui.add_dropdown("Show", options=FILTERS, initial_value=ALL)
        self.next_unlabeled = gui.add_button("Next unlabeled", icon=viser.Icon.PLAYER_SKIP_FORWARD)
        self.progress = gui.add_markdown("")
