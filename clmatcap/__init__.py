"""clmatcap: MatCap decomposition for dynamic appearance manipulation, on OpenCL.

Implements Zubiaga, Muñoz, Belcour, Bosch and Barla, "MatCap Decomposition for
Dynamic Appearance Manipulation" (EGSR 2015): a MatCap is split into low- and
high-frequency components, each component's material filter is estimated
(base colour α0, variance ν, slope µ), and each is unwarped into a dual
paraboloid map whose blind spot is inpainted.
"""

__version__ = "0.1.0"
