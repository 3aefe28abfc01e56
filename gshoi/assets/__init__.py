"""Files shipped with gshoi: the default denoiser checkpoints and the demo's object and sequence.

``denoiser/<repr>/`` holds ``model.safetensors`` + ``config.json`` (made by ``gshoi train``);
``demo/`` holds one benchmark test object (``gaussians.ply``, ``mesh.obj``) and one of its
sequences (``gt.npz``, ``noisy.npz``), copied by ``python -m gshoi.assets.make_demo``.
"""
