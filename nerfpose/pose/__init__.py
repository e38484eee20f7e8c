"""Render-and-compare pose estimation: renderers (NeRF, mesh), crops, hypotheses, networks,
training and estimation. May import geometry, formats, assets, spec (shader albedos), data, nerf and eval; never bpy."""
