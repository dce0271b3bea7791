"""Data-driven design (Theorem 2, Lemmas 1 and 3, Theorem 3, Algorithm 1).

The one rule: nothing here imports :mod:`ddism_lab.plant`. Design code receives data
(:class:`ddism_lab.data.Dataset`), the dictionary, the known ``D_i`` and the perturbation bound.
"""
