"""S2D-Dec: the spiral-convolution decoder from 68 landmark displacements to dense displacements (mm).

Modules: ``hierarchy`` (decimation levels, down/up-sampling), ``spirals`` (spiral neighbourhoods),
``layers`` (SpiralConv, Upsample), ``decoder`` (S2DDecoder), ``losses``, ``train``, ``checkpoint``.
"""
