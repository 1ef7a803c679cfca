"""The neural backends' shared runtime (perception/models.py) and their one-sentence errors.

None of these tests needs torch: missing packages are simulated by putting None into
``sys.modules`` (an import then raises ImportError), and torch / huggingface_hub by small fakes.
"""
import subprocess
import sys
import time
import types

import numpy as np
import pytest

from perception.depth import DEPTH, DepthConfig
from perception.depth_anything import DepthAnythingConfig
from perception.frame import Frame, intrinsic_matrix
from perception.models import BackendUnavailable, GpuPeak, require, resolve_weights, torch_device
from perception.segmentation import SEGMENTERS, Florence2Sam2Config, SegmentationConfig

WORKSPACE = np.array([[-0.5, -0.5, 0.0], [0.5, 0.5, 0.5]])


def one_sentence(msg: str) -> bool:
    return "\n" not in msg and ". " not in msg.rstrip(".")


def tiny_frame() -> Frame:
    rgb = np.full((24, 32, 3), 128, np.uint8)
    return Frame(rgb, np.full((24, 32), 1.0, np.float32), intrinsic_matrix(30, 30, 16, 12), np.eye(4))


def test_importing_the_stages_imports_no_model_library():
    code = ("import sys, perception.segmentation, perception.depth, perception.models, app.perceive, app.config; "
            "print(sorted(m for m in ('torch', 'transformers', 'huggingface_hub') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_require_names_what_to_install(monkeypatch):
    assert require("json", "x") is __import__("json")
    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(BackendUnavailable) as e:
        require("torch", "florence2_sam2")
    assert str(e.value) == "the florence2_sam2 backend needs torch: pip install 'twinpick[models]'"
    assert isinstance(e.value.__cause__, ImportError)


@pytest.mark.parametrize("missing", ["torch", "transformers"])
def test_backends_without_the_extra_say_what_to_install(monkeypatch, tmp_path, missing):
    monkeypatch.setitem(sys.modules, missing, None)
    if missing != "torch":  # torch is imported first: present (or a stand-in), so the next one is named
        monkeypatch.setitem(sys.modules, "torch", sys.modules.get("torch") or fake_torch(cuda=False))
    for d in ("florence", "sam2", "depth"):
        (tmp_path / d).mkdir()
    seg = Florence2Sam2Config(florence_model=str(tmp_path / "florence"), sam2_model=str(tmp_path / "sam2"))
    with pytest.raises(BackendUnavailable) as e:
        SEGMENTERS["florence2_sam2"](tiny_frame(), "", SegmentationConfig(florence2_sam2=seg), workspace=WORKSPACE)
    assert str(e.value) == f"the florence2_sam2 backend needs {missing}: pip install 'twinpick[models]'"
    depth = DepthConfig(depth_anything_v2=DepthAnythingConfig(model=str(tmp_path / "depth")))
    with pytest.raises(BackendUnavailable) as e:
        DEPTH["depth_anything_v2"](tiny_frame(), np.ones((24, 32), bool), depth)
    assert str(e.value) == f"the depth_anything_v2 backend needs {missing}: pip install 'twinpick[models]'"


def test_backends_name_the_missing_weights_folder(tmp_path):
    missing = str(tmp_path / "nowhere" / "Florence-2-base")
    seg = SegmentationConfig(florence2_sam2=Florence2Sam2Config(florence_model=missing))
    with pytest.raises(BackendUnavailable) as e:
        SEGMENTERS["florence2_sam2"](tiny_frame(), "", seg, workspace=WORKSPACE)
    assert missing in str(e.value) and "florence2_sam2" in str(e.value) and one_sentence(str(e.value))
    depth = DepthConfig(depth_anything_v2=DepthAnythingConfig(model=str(tmp_path / "da")))
    with pytest.raises(BackendUnavailable, match="depth_anything_v2.*da"):
        DEPTH["depth_anything_v2"](tiny_frame(), np.ones((24, 32), bool), depth)


def test_resolve_weights_looks_in_the_folder_then_weights_dir(tmp_path):
    own = tmp_path / "mine"
    own.mkdir()
    assert resolve_weights(str(own), backend="b") == str(own)
    root = tmp_path / "weights"
    for layout in ("org/Model-A", "org--Model-B", "Model-C"):
        (root / layout).mkdir(parents=True)
    assert resolve_weights("org/Model-A", str(root), backend="b") == str(root / "org/Model-A")
    assert resolve_weights("org/Model-B", str(root), backend="b") == str(root / "org--Model-B")
    assert resolve_weights("org/Model-C", str(root), backend="b") == str(root / "Model-C")


class FakeHub:
    """huggingface_hub stand-in: records the calls, holds one cached model."""

    class LocalEntryNotFoundError(FileNotFoundError):
        pass

    def __init__(self, cached: dict):
        self.cached, self.calls = cached, []

    def snapshot_download(self, repo_id, local_files_only=False):
        self.calls.append((repo_id, local_files_only))
        if repo_id in self.cached:
            return self.cached[repo_id]
        raise self.LocalEntryNotFoundError(f"{repo_id} not in the cache")


def test_resolve_weights_reads_the_cache_offline_and_names_every_place(monkeypatch, tmp_path):
    hub = FakeHub({"org/cached": str(tmp_path)})
    monkeypatch.setitem(sys.modules, "huggingface_hub", types.SimpleNamespace(snapshot_download=hub.snapshot_download))
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    assert resolve_weights("org/cached", backend="b") == str(tmp_path)
    with pytest.raises(BackendUnavailable) as e:
        resolve_weights("org/absent", str(tmp_path / "w"), backend="depth_anything_v2")
    msg = str(e.value)
    assert "'org/absent'" in msg and str(tmp_path / "w" / "org--absent") in msg and str(tmp_path / "hub") in msg
    assert "downloads are off" in msg and one_sentence(msg)
    assert all(local for _, local in hub.calls)  # never a download unless allowed
    with pytest.raises(BackendUnavailable):
        resolve_weights("org/absent", backend="b", allow_download=True)
    assert hub.calls[-1] == ("org/absent", False)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")  # offline mode wins over the config flag
    with pytest.raises(BackendUnavailable, match="HF_HUB_OFFLINE"):
        resolve_weights("org/absent", backend="b", allow_download=True)
    assert hub.calls[-1] == ("org/absent", True)


def test_resolve_weights_without_huggingface_hub_or_with_a_bad_name(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "huggingface_hub", None)
    with pytest.raises(BackendUnavailable, match=r"needs huggingface_hub: pip install 'twinpick\[models\]'"):
        resolve_weights("org/model", backend="b")
    with pytest.raises(BackendUnavailable, match="no Hugging Face id"):
        resolve_weights(str(tmp_path / "missing folder"), backend="b")
    with pytest.raises(BackendUnavailable, match="needs a model"):
        resolve_weights("", backend="b")


def fake_torch(cuda: bool):
    cuda_ns = types.SimpleNamespace(is_available=lambda: cuda)
    return types.SimpleNamespace(device=lambda name: ("device", name), float32="f32", float16="f16", cuda=cuda_ns,
                                 __version__="0.0-fake")


def test_torch_device(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", fake_torch(cuda=False))
    assert torch_device() == (("device", "cpu"), "f32")
    assert torch_device("cpu") == (("device", "cpu"), "f32")
    with pytest.raises(BackendUnavailable, match="no CUDA"):
        torch_device("cuda")
    with pytest.raises(ValueError, match="device must be one of"):
        torch_device("tpu")
    monkeypatch.setitem(sys.modules, "torch", fake_torch(cuda=True))
    assert torch_device() == (("device", "cuda"), "f16")
    assert torch_device("cuda:float32") == (("device", "cuda"), "f32")
    assert torch_device("cpu") == (("device", "cpu"), "f32")


def test_gpu_peak_on_the_cpu_times_and_records_no_memory(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", fake_torch(cuda=False))
    with GpuPeak() as g:
        time.sleep(0.02)
    assert g.peak_mb == 0.0 and 0.015 < g.seconds < 1.0 and g.ms == pytest.approx(1e3 * g.seconds)
