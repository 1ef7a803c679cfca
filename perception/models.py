"""The runtime the neural backends share: optional imports, local weights, the device, GPU peaks.

Neural backends (Florence-2 + SAM2 segmentation, Depth Anything v2 depth, Hunyuan3D-2 generation)
need the optional extra ``models`` (torch, transformers, ...). Nothing here imports torch at module
import: ``import perception.models`` is free, and a backend calls :func:`require` only when it runs.

Weights are never downloaded unless the caller allows it (``allow_download``, a config flag): they
come from a folder, a configured weights folder, or the Hugging Face cache, which
``huggingface_hub`` reads with ``local_files_only`` (``HF_HUB_OFFLINE=1`` is respected either way).

Everything that cannot run raises :class:`BackendUnavailable` with one sentence saying what to
install, or which model id or folder is missing and where it was looked for.

Usage::

    from perception.models import GpuPeak, require, resolve_weights, torch_device
    transformers = require("transformers", "depth_anything_v2")
    path = resolve_weights("depth-anything/Depth-Anything-V2-Small-hf", cfg.weights_dir, backend="depth_anything_v2")
    device, dtype = torch_device(cfg.device)
    with GpuPeak(device) as peak:
        ...
    peak.seconds, peak.peak_mb
"""
from __future__ import annotations

import importlib
import os
import re
import sys
import time
import typing
from dataclasses import field
from pathlib import Path
from typing import Literal

from perception.params import spec

#: what ``pip install`` needs when a module of the extra is missing (module -> distribution)
_DISTRIBUTIONS = {"huggingface_hub": "huggingface-hub"}

#: a Hugging Face repository id: ``name`` or ``owner/name`` of letters, digits, ``-_.``
_HF_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*(/[A-Za-z0-9][A-Za-z0-9_.\-]*)?$")

#: A model backend's ``device`` setting: auto (CUDA in float16 when available, else the CPU in
#: float32), or one of these explicitly.
DevicePreference = Literal["auto", "cpu", "cuda", "cuda:float16", "cuda:float32"]
DEVICE_PREFERENCES = typing.get_args(DevicePreference)


def device_field():
    """The ``device`` field of a model backend's config dataclass."""
    return field(default="auto", metadata=spec(doc="auto: CUDA in float16 when available, else the CPU in float32"))


class BackendUnavailable(RuntimeError):
    """A chosen backend cannot run; the message is one sentence: what to install, or which model id
    or folder is missing (and every place looked in)."""


def require(module: str, backend: str, extra: str = "models"):
    """Import ``module`` for ``backend``, or say in one sentence what to install.

    Parameters
    ----------
    module : str, e.g. "torch", "transformers"
    backend : str, the config name of the backend that needs it (for the message)
    extra : str, the twinpick extra that provides it

    Returns
    -------
    the imported module

    Raises
    ------
    BackendUnavailable when the import fails (the original ImportError is its ``__cause__``).
    """
    try:
        return importlib.import_module(module)
    except ImportError as e:
        top = module.split(".")[0]
        missing = getattr(e, "name", None) or top
        hint = "" if missing.split(".")[0] == top else f" (importing it failed on {missing})"
        raise BackendUnavailable(f"the {backend} backend needs {module}{hint}: pip install 'twinpick[{extra}]'") from e


def _hf_cache_dir() -> str:
    """Where huggingface_hub looks for cached models (for the message only)."""
    if os.environ.get("HF_HUB_CACHE"):
        return os.environ["HF_HUB_CACHE"]
    home = os.environ.get("HF_HOME") or os.path.join(os.environ.get("XDG_CACHE_HOME", "~/.cache"), "huggingface")
    return os.path.join(os.path.expanduser(home), "hub")


def _offline() -> bool:
    return os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")


def resolve_weights(model: str, weights_dir: str = "", *, backend: str, allow_download: bool = False) -> str:
    """A local folder holding ``model``'s weights.

    Looked for in this order:

    1. ``model`` itself, when it is an existing folder;
    2. in ``weights_dir`` (when given): ``weights_dir/<model>``, ``weights_dir/<model with "/" -> "--">``
       and ``weights_dir/<last part of the id>``;
    3. the Hugging Face cache, through ``huggingface_hub.snapshot_download(model,
       local_files_only=True)`` — or, only when ``allow_download`` and ``HF_HUB_OFFLINE`` is not set,
       a download into that cache.

    Parameters
    ----------
    model : str, a Hugging Face id ("florence-community/Florence-2-base") or a folder path
    weights_dir : str, a folder of downloaded models ("" or "~/..." allowed)
    backend : str, the config name of the backend asking (for the message)
    allow_download : bool, let huggingface_hub download a model missing from the cache

    Returns
    -------
    str, an existing folder (pass it to ``from_pretrained``)

    Raises
    ------
    BackendUnavailable naming the id and every place looked in, or what to install when a Hugging
    Face id must be looked up without huggingface_hub.
    """
    if not isinstance(model, str) or not model.strip():
        raise BackendUnavailable(f"the {backend} backend needs a model: a Hugging Face id or a folder, got {model!r}")
    model = model.strip()
    looked = []
    path = Path(model).expanduser()
    if path.is_dir():
        return str(path)
    looked.append(f"{path} (not a folder)")
    if weights_dir:
        root = Path(weights_dir).expanduser()
        names = dict.fromkeys([model, model.replace("/", "--"), model.rstrip("/").split("/")[-1]])
        for name in names:
            candidate = root / name
            if candidate.is_dir():
                return str(candidate)
            looked.append(str(candidate))
    if not _HF_ID.match(model):
        raise BackendUnavailable(f"the {backend} backend cannot find the model folder {model!r}: looked in "
                                 f"{', '.join(looked)}, and it is no Hugging Face id")
    hub = require("huggingface_hub", backend)
    download = allow_download and not _offline()
    try:
        return hub.snapshot_download(model, local_files_only=not download)
    except Exception as e:  # LocalEntryNotFoundError, RepositoryNotFoundError, connection errors, ...
        looked.append(f"the Hugging Face cache {_hf_cache_dir()}")
        how = ("the download failed too" if download else
               "downloads are off (HF_HUB_OFFLINE is set)" if allow_download else
               "downloads are off: put the model there or in weights_dir, or allow the download in the config")
        raise BackendUnavailable(f"the {backend} backend cannot find the weights of {model!r}: looked in "
                                 f"{', '.join(looked)}; {how} ({type(e).__name__})") from e


def torch_device(preference: str = "auto") -> tuple["torch.device", "torch.dtype"]:  # noqa: F821
    """The device and floating-point type a backend runs in.

    Parameters
    ----------
    preference : "auto" (CUDA when available, else the CPU), "cpu", "cuda" / "cuda:float16"
        (half precision), "cuda:float32"

    Returns
    -------
    (torch.device, torch.dtype): float32 on the CPU always; float16 on CUDA unless "cuda:float32"
    (or "auto" on a machine without CUDA, which is the CPU in float32)

    Raises
    ------
    ValueError for another preference; BackendUnavailable when torch is missing or CUDA is asked
    for and not available.
    """
    if preference not in DEVICE_PREFERENCES:
        raise ValueError(f"device must be one of {', '.join(DEVICE_PREFERENCES)}, got {preference!r}")
    torch = require("torch", "neural")
    cuda = torch.cuda.is_available()
    if preference.startswith("cuda") and not cuda:
        raise BackendUnavailable(f"device {preference!r} was asked for but torch {torch.__version__} sees no CUDA "
                                 f"device: use device 'auto' or 'cpu', or install a CUDA build of torch")
    if preference == "cpu" or not cuda:
        return torch.device("cpu"), torch.float32
    return torch.device("cuda"), (torch.float32 if preference == "cuda:float32" else torch.float16)


class GpuPeak:
    """Wall time and peak CUDA memory of a block (the paper's "component GPU peak memory").

    On entry, when the block runs on CUDA, the device is synchronised and its peak-allocation
    statistics are reset; on exit it is synchronised again and ``peak_mb`` read. Blocks must not be
    nested on the same device (an inner one resets the outer one's peak).

    Parameters
    ----------
    device : torch.device or str or None; None: CUDA when torch is already imported and sees a
        CUDA device. A CPU device records no memory.

    Attributes
    ----------
    seconds : float, wall time of the block, s
    peak_mb : float, the most memory torch allocated on the device during the block, MiB (0.0 on
        the CPU)
    """

    def __init__(self, device=None):
        self.device = device
        self.seconds = 0.0
        self.peak_mb = 0.0
        self._cuda = None
        self._t0 = 0.0

    @property
    def ms(self) -> float:
        """Wall time, ms."""
        return 1e3 * self.seconds

    def _torch_cuda(self):
        torch = sys.modules.get("torch")
        if torch is None:
            return None
        if self.device is None:
            return torch if torch.cuda.is_available() else None
        return torch if torch.device(self.device).type == "cuda" else None

    def __enter__(self) -> "GpuPeak":
        self._cuda = self._torch_cuda()
        if self._cuda is not None:
            dev = self.device if self.device is not None else self._cuda.cuda.current_device()
            self._cuda.cuda.synchronize(dev)
            self._cuda.cuda.reset_peak_memory_stats(dev)
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        if self._cuda is not None:
            dev = self.device if self.device is not None else self._cuda.cuda.current_device()
            self._cuda.cuda.synchronize(dev)
            self.peak_mb = float(self._cuda.cuda.max_memory_allocated(dev)) / 2 ** 20
        self.seconds = time.perf_counter() - self._t0
