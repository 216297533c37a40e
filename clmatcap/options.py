"""The choices of every decomposition setting, in one place (no heavy imports).

:class:`clmatcap.decompose.pipeline.Settings` checks against these, TOML manifests
(:mod:`clmatcap.batch.manifest`) and the command line (:mod:`clmatcap.cli.main`) offer
them, so the three cannot drift apart.
"""

from __future__ import annotations

#: Setting name -> its allowed values (first: the default).
CHOICES = {
    "opening": ("robust", "blocks", "reference"),
    "colorspace": ("auto", "srgb", "linear"),
    "signal": ("auto", "value", "derivative"),
    "signal_low": ("auto", "value", "derivative"),
    "signal_high": ("auto", "value", "derivative"),
    "working_space": ("linear", "encoded"),
    "denoise": ("auto", "off"),
}

#: Largest untrusted rim band a user may ask for, pixels.
RIM_BAND_MAX = 256.0
