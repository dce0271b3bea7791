"""ddism_lab: data-driven integral sliding-mode control of large-scale networks.

Implements "From Data to Sliding Mode Control of Uncertain Large-Scale Networks with
Unknown Dynamics" (Samari, Incremona, Ferrara, Lavaei).
"""

__version__ = "0.1.0"
