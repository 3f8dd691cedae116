"""The "Images" panel: the RGB image with 2D boxes and order numbers, and the depth colour map."""
from __future__ import annotations

import viser

from .image_views import placeholder_image
from .scene_view import SceneViewData


class ImagesPanel:
    def __init__(self, gui: viser.GuiApi) -> None:
        blank = placeholder_image()
        self.rgb = gui.add_image(blank, label="RGB · boxes · manipulation order", format="jpeg",
                                 jpeg_quality=85)
        self.depth = gui.add_image(blank, label="Depth (near = red, no reading = black)",
                                   format="jpeg", jpeg_quality=85)

    def show(self, view: SceneViewData) -> None:
        self.rgb.image = view.overlay
        self.depth.image = view.depth_image

    def show_blank(self, text: str) -> None:
        blank = placeholder_image(text=text)
        self.rgb.image = blank
        self.depth.image = blank
