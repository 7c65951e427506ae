"""Pictures drawn with numpy alone: the latent map, the motion graph, a
contact sheet of a motion, and PNG files.  Nothing in the maths imports
this package; the colours it shares with the query results live in
``core.colours``."""
from .canvas import Canvas
from .contact_sheet import contact_sheet
from .graph_picture import render_graph
from .map_picture import render_map
from .png import read_png, to_blender_pixels, write_png

__all__ = ["Canvas", "contact_sheet", "read_png", "render_graph", "render_map", "to_blender_pixels", "write_png"]
