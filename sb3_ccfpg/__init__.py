"""CCFPG for Stable-Baselines3.

The algorithm (CCFPG, CCFPG without attention, FACMAC) is being built; until it lands this
package holds no public API. The environments it trains on are in :mod:`ccfpg_envs`.
"""

__all__: list[str] = []
__version__ = "0.1.0"
