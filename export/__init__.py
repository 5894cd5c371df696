"""ONNX export of the trained Motion3DGAN generator and S2D-Dec, with their contracts."""
