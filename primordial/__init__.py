"""Primordial learning: skills extracted from demonstrations by the same SVD machinery.

Built on :mod:`calibration.factorization`; pure numpy/scipy, no PyBullet.
"""
