"""Checkpoints: weights as safetensors with a JSON config beside them; nothing is ever unpickled.

A checkpoint `NAME` is `NAME.safetensors` + `NAME.json`. The JSON says what the weights are (kind,
skill, architecture, schedule, the state normalisation they were trained on, data hash, versions,
metrics). Loading checks all of it against the code before any weight is used: a corrupt file, a
wrong kind, a different architecture or normalisation, or missing/extra/misshapen tensors each give
a `CheckpointError` that says which.
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

FORMAT = 1


class CheckpointError(ValueError):
    pass


def versions() -> dict:
    import numpy

    return {"torch": torch.__version__, "numpy": numpy.__version__, "python": platform.python_version(), "format": FORMAT}


def save(path: str | Path, module: torch.nn.Module, config: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    save_file(tensors, str(path.with_suffix(".safetensors")))
    path.with_suffix(".json").write_text(json.dumps({**config, "format": FORMAT, "versions": versions()}, indent=1) + "\n")


def read_config(path: str | Path) -> dict:
    p = Path(path).with_suffix(".json")
    if not p.exists():
        raise CheckpointError(f"{p}: no checkpoint config (expected beside {Path(path).with_suffix('.safetensors').name})")
    try:
        config = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{p}: config is not valid JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(config, dict):
        raise CheckpointError(f"{p}: config must be a JSON object")
    if config.get("format") != FORMAT:
        raise CheckpointError(f"{p}: checkpoint format {config.get('format')!r}, this code reads {FORMAT}")
    return config


def expect(config: dict, key: str, value, path: str | Path) -> None:
    if config.get(key) != value:
        raise CheckpointError(f"{Path(path).with_suffix('.json')}: {key} is {config.get(key)!r}, expected {value!r}")


def load_weights(path: str | Path, module: torch.nn.Module) -> None:
    """Load weights into `module`, requiring exactly its tensors with exactly its shapes."""
    p = Path(path).with_suffix(".safetensors")
    if not p.exists():
        raise CheckpointError(f"{p}: missing weights file")
    try:
        tensors = load_file(str(p))
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{p}: not a readable safetensors file ({e})") from None
    own = module.state_dict()
    missing, extra = sorted(set(own) - set(tensors)), sorted(set(tensors) - set(own))
    if missing or extra:
        raise CheckpointError(f"{p}: tensors do not match the model (missing {missing[:3]}, unexpected {extra[:3]})")
    for k, v in own.items():
        if tensors[k].shape != v.shape:
            raise CheckpointError(f"{p}: {k} has shape {tuple(tensors[k].shape)}, the model expects {tuple(v.shape)}")
        if not torch.isfinite(tensors[k]).all():
            raise CheckpointError(f"{p}: {k} holds non-finite values")
    module.load_state_dict({k: t.to(own[k].dtype) for k, t in tensors.items()})
