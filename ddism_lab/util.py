"""Small helpers shared by the config, simulator and recorders."""

from __future__ import annotations

from typing import Any

__all__ = ["to_plain"]


def to_plain(cfg: Any) -> Any:
    """DictConfig/ListConfig -> plain dict/list (interpolations resolved); others unchanged.

    Examples
    --------
    >>> from omegaconf import OmegaConf
    >>> to_plain(OmegaConf.create({"a": 1, "b": "${a}"}))
    {'a': 1, 'b': 1}
    >>> to_plain([1, 2])
    [1, 2]
    """
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(cfg, DictConfig | ListConfig):
            return OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    return cfg
