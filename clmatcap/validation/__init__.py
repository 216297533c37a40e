"""Known answers: synthetic MatCaps from the paper's forward model, the
built-in samples, lighting-rotation ground truth and the benchmark."""
