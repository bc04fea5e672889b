"""What users look at besides the figures, under the names the library has always offered: a picture of
a diagram (home: :mod:`diagrams.results.diagram_picture`) and an offline Meshcat animation of a finished
run (home: :mod:`diagrams.results.animation`). Nothing is implemented here; the names are re-exported so
that ``from diagrams.results.visualization import write_diagram_picture, record_animation`` keeps working.
"""
from __future__ import annotations

from diagrams.results.animation import EXTERNAL_SCRIPT, record_animation, record_robot_animation
from diagrams.results.diagram_picture import graphviz_available, write_diagram_picture

__all__ = ["write_diagram_picture", "record_animation", "record_robot_animation", "graphviz_available",
           "EXTERNAL_SCRIPT"]
