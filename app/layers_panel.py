"""The "Layers" folder: one checkbox per 3D layer, the point-colour mode, a reset-view button.
Shows controls; the session wires their events to SceneLayers."""
from __future__ import annotations

import viser

from .scene_layers import LAYERS, ColorMode, LayerState

COLOR_MODE_LABELS: dict[str, ColorMode] = {"RGB": "rgb", "Instances": "instances"}


class LayersPanel:
    def __init__(self, gui: viser.GuiApi, state: LayerState) -> None:
        with gui.add_folder("Layers"):
            self.checkboxes = {name: gui.add_checkbox(name.capitalize(),
                                                      initial_value=getattr(state, name))
                               for name in LAYERS}
            initial = next(k for k, v in COLOR_MODE_LABELS.items() if v == state.color_mode)
            self.color_mode = gui.add_dropdown("Point colours", options=tuple(COLOR_MODE_LABELS),
                                               initial_value=initial)
            self.reset_view = gui.add_button("Reset view", icon=viser.Icon.FOCUS_CENTERED)
