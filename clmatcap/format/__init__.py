"""The on-disk format: the output set of a decomposition (two EXR maps and the JSON sidecar), its schemas,
and the EXR header attributes.

:mod:`~clmatcap.format.sidecar` (the typed :class:`~clmatcap.format.sidecar.Sidecar`, the set's
identity, the one writer of sets), :mod:`~clmatcap.format.integrity` (the header check of a set),
:mod:`~clmatcap.format.verdicts` (quality verdicts), :mod:`~clmatcap.format.files` (the package's one
atomic writer and one file hash).
"""
