"""Independent certificates of the stored sets (METHOD §5).

This package deliberately shares no code with the construction
(:mod:`setsynth.geometry`, :mod:`setsynth.synthesis`): it reads raw arrays,
enumerates vertices with cddlib (the construction uses Qhull), and checks
every property with its own support-function arithmetic and its own LPs
(``scipy.optimize.linprog``). :mod:`.exact` redoes the checks in rational
arithmetic (cddlib's GMP mode, Python fractions).
"""
from .checks import FamilyData, Certificate, certify_family

__all__ = ["FamilyData", "Certificate", "certify_family"]
