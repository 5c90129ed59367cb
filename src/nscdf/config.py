"""Stage configuration: params.yaml plus Hydra-style overrides, resolved with OmegaConf.

Only stage scripts call this; library code takes typed arguments. Overrides use Hydra's
syntax for the common cases: ``key.sub=value`` replaces an existing key (an unknown key is
an error, as in Hydra), ``+key=value`` adds a new one. The scale preset is chosen with
``scale=quick|paper``; sections refer to it through interpolations such as
``${scales.${scale}.generate.n_obstacles}``.

Example:
    >>> cfg = load_params(["train.lr=3e-4"])  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import yaml
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

__all__ = ["load_params", "split_stage_args"]


def split_stage_args(argv: Sequence[str], stage_keys: Sequence[str] = ("system", "family")) -> tuple[dict, list[str]]:
    """Separate stage selectors (``system=sc4``) from params overrides."""
    selectors, overrides = {}, []
    for arg in argv:
        if "=" not in arg:
            raise ValueError(f"expected key=value, got {arg!r}")
        key = arg.split("=", 1)[0]
        if key in stage_keys:
            selectors[key] = arg.split("=", 1)[1]
        else:
            overrides.append(arg)
    return selectors, overrides


def load_params(overrides: Sequence[str] = (), path: str | Path = "params.yaml") -> DictConfig:
    """Load ``params.yaml``, apply overrides, resolve interpolations.

    Raises:
        ValueError: malformed file, malformed override or unknown key.
    """
    path = Path(path)
    try:
        cfg = OmegaConf.load(path)
    except FileNotFoundError:
        raise ValueError(f"params file {path} not found (run from the project root)") from None
    except (OmegaConfBaseException, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: malformed params file: {exc}") from exc
    if not isinstance(cfg, DictConfig):
        raise ValueError(f"{path}: top level must be a mapping")
    add = [o[1:] for o in overrides if o.startswith("+")]
    replace = [o for o in overrides if not o.startswith("+")]
    for o in replace:
        if "=" not in o:
            raise ValueError(f"override {o!r} is not of the form key=value")
    try:
        OmegaConf.set_struct(cfg, True)
        cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(replace))
        OmegaConf.set_struct(cfg, False)
        cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(add))
        OmegaConf.resolve(cfg)
    except ConfigKeyError as exc:
        raise ValueError(f"unknown params key in overrides {list(replace)}: {exc.msg if hasattr(exc, 'msg') else exc} (use +key=value to add one)") from exc
    except OmegaConfBaseException as exc:
        raise ValueError(f"bad params override or interpolation: {exc}") from exc
    return cfg
