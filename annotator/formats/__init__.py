"""Dataset formats: import VMRD, REGRAD and RGB-D captures; export VMRD and COCO.

Every importer writes scene folders into its output folder only, each complete or not at all,
and returns an ``ImportReport`` listing each skipped file or line as ``file:line: what``.
"""
from .coco import export_coco
from .grasp_rect import corners_to_grasp, grasp_to_corners
from .regrad import import_regrad
from .report import ImportReport, Problem
from .rgbd import import_rgbd
from .vmrd import export_vmrd, import_vmrd

__all__ = ["ImportReport", "Problem", "corners_to_grasp", "export_coco", "export_vmrd",
           "grasp_to_corners", "import_regrad", "import_rgbd", "import_vmrd"]
