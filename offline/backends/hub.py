"""Optional packages and local weights for the learned back-ends; nothing here ever reaches a model hub.

Weights are read from a local path the user gives, or else from the Hugging Face cache of a checkpoint
fetched earlier (``hf download REPO``) -- always with ``local_files_only`` and the hub's offline switch
on, so a missing checkpoint is a clear BackendUnavailable, never a download.
"""

from __future__ import annotations

import importlib
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Iterator

from gvhc.offline.backends.base import BackendUnavailable

_OFFLINE_ENV = ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE", "HF_DATASETS_OFFLINE")


def require(module: str, what: str, install: str) -> ModuleType:
    """Import `module` or raise BackendUnavailable naming the back-end and how to install the package."""
    try:
        return importlib.import_module(module)
    except (ImportError, RuntimeError, OSError) as e:  # a broken binary wheel raises RuntimeError/OSError
        raise BackendUnavailable(f"{what} needs the Python package {module.split('.')[0]!r}, which is not "
                                 f"usable here ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); "
                                 f"install: {install}") from None


@contextmanager
def hub_offline() -> Iterator[None]:
    """HF_HUB_OFFLINE=1 (and its aliases) for the duration, also for a huggingface_hub imported earlier
    (it reads the variable once, at import); the previous state is restored afterwards."""
    saved = {k: os.environ.get(k) for k in _OFFLINE_ENV}
    os.environ.update({k: "1" for k in _OFFLINE_ENV})
    consts = sys.modules.get("huggingface_hub.constants")
    saved_const = getattr(consts, "HF_HUB_OFFLINE", None)
    if consts is not None:
        consts.HF_HUB_OFFLINE = True
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        consts = sys.modules.get("huggingface_hub.constants")  # it may have been first imported inside
        if consts is not None:
            was = saved_const if saved_const is not None else any(
                (saved[k] or "").upper() in ("1", "ON", "YES", "TRUE") for k in _OFFLINE_ENV)
            consts.HF_HUB_OFFLINE = was


def local_weights(given: Path | None, repo_id: str, what: str, option: str, filename: str | None = None) -> Path:
    """A local checkpoint: `given` (a folder, or a file when `filename` is set), else the offline hub cache
    of `repo_id`. Raises BackendUnavailable saying what to pass when neither exists."""
    how = (f"pass {option} (a local copy of the {repo_id} checkpoint"
           + (f", its {filename}" if filename else "") + f", e.g. made with `hf download {repo_id}` on a "
           "machine that reaches the hub)")
    if given is not None:
        p = Path(given).expanduser()
        if filename and p.is_dir():
            p = p / filename
        if not p.exists():
            raise BackendUnavailable(f"{what}: weights {p} not found; {how}")
        return p
    try:
        with hub_offline():
            if filename:
                from huggingface_hub import hf_hub_download

                return Path(hf_hub_download(repo_id, filename, local_files_only=True))
            from huggingface_hub import snapshot_download

            return Path(snapshot_download(repo_id, local_files_only=True))
    except Exception:  # not in the cache (or huggingface_hub absent): the same advice either way
        raise BackendUnavailable(f"{what}: no local weights; {how}") from None


def torch_device(device: str) -> str:
    """'auto' -> 'cuda' when a GPU is usable, else 'cpu'; anything else as given."""
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"
