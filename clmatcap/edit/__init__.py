"""Using a decomposition (paper §5): the appearance model, edits, rendering,
spherical blur (kernels/blur.cl, kernels/render.cl) and painting."""
