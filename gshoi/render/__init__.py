"""Rendering: cameras (:mod:`camera`), the differentiable torch 2DGS reference rasteriser
(:mod:`reference`), fast batched depth for thousands of tiny cameras (:mod:`fast_depth`, numba on
CPU and torch on CUDA, with the brute-force torch reference in :mod:`_depth_torch`), candidate
culling, and numpy/Pillow previews of meshes and scenes (:mod:`preview`)."""
