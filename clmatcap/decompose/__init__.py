"""The decomposition of one MatCap (paper §3–§4), one module per stage.

separate (opening, kernels/separate.cl) → estimate (α0, ν, µ; kernels/signatures.cl
and the forward-model fit in lobes) → paraboloid (unwarp, kernels/paraboloid.cl) →
inpaint (blind spot); :mod:`.pipeline` runs them in order and writes the files,
and :mod:`.quality` judges what came out."""
