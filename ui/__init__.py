"""OrthoFace user interface: menus and file handlers (``menus``), panels. Draw only, no data changes."""
