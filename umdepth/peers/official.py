"""Import and drive the official ManyDepth / Monodepth2 code (see :mod:`umdepth.peers`).

Nothing here re-implements their methods: :func:`build_manydepth_trainer` runs ManyDepth's own
``Trainer.__init__`` (its networks, optimiser and SSIM/geometry layers at its default options) over a
stand-in dataset that holds no data, and :func:`manydepth_train_step` is its training-loop body:
``process_batch``, ``zero_grad``, ``backward``, ``step``.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.metadata
import importlib.util
import io
import os
import sys
import types
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.data import Dataset

__all__ = [
    "PEER_DISTRIBUTIONS",
    "peers_missing",
    "install_torchvision_standin",
    "is_standin",
    "import_manydepth",
    "monodepth2_module",
    "build_manydepth_trainer",
    "manydepth_inputs",
    "manydepth_train_step",
]

#: the registry distributions of the ``peers`` extra
PEER_DISTRIBUTIONS: tuple[str, ...] = ("manydepth", "monodepth2")
#: ManyDepth's trainer and encoder modules set these to "1" when imported (for its DataLoader workers);
#: they are put back so a process that imports the peer keeps its own thread settings
_THREAD_ENV = ("MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS", "OMP_NUM_THREADS")
_TORCHVISION_MODULES = ("torchvision", "torchvision.models", "torchvision.models.resnet", "torchvision.transforms")


def peers_missing() -> list[str]:
    """The peer distributions that are not installed (``make setup`` installs them)."""
    missing = []
    for name in PEER_DISTRIBUTIONS:
        try:
            importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            missing.append(name)
    return missing


def is_standin(module: types.ModuleType | None) -> bool:
    """True for a module served by :mod:`umdepth.peers` in place of a missing one."""
    return bool(getattr(module, "STANDIN", False))


def install_torchvision_standin() -> types.ModuleType:
    """``sys.modules["torchvision"]``: the real package when it imports, else the stand-in (with submodules).

    Idempotent. A torchvision that fails part-way (a wheel built for another torch raises at import) leaves
    no half-initialised ``torchvision.*`` entries behind; the stand-in's ``STANDIN_REASON`` says what failed.

    Returns:
        The module now answering to ``import torchvision``.
    """
    present = sys.modules.get("torchvision")
    if present is not None:
        return present
    try:
        import torchvision  # noqa: F401

        return sys.modules["torchvision"]
    except Exception as exc:  # ModuleNotFoundError when absent; a mismatched wheel raises RuntimeError/OSError
        reason = f"{type(exc).__name__}: {exc}"
    for name in [n for n in sys.modules if n == "torchvision" or n.startswith("torchvision.")]:
        del sys.modules[name]
    from umdepth.peers import torchvision_standin as tv

    tv.STANDIN_REASON = reason
    for name, module in zip(_TORCHVISION_MODULES, (tv, tv.models, tv.models.resnet, tv.transforms)):
        sys.modules[name] = module
    return tv


class _NoOpWriter:
    """tensorboardX's ``SummaryWriter``, recording nothing (the peers' trainers create two; we never log)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        return lambda *args, **kwargs: None


class _NoDataset(Dataset):
    """A ManyDepth dataset class that holds no data: ``Trainer.__init__`` builds its loaders from it."""

    def __init__(
        self,
        data_path: str,
        filenames: Sequence[str],
        height: int,
        width: int,
        frame_idxs: Sequence[int],
        num_scales: int,
        is_train: bool = False,
        img_ext: str = ".jpg",
        **kwargs: Any,
    ) -> None:
        self.filenames = list(filenames)

    def __len__(self) -> int:
        return len(self.filenames)

    def __getitem__(self, index: int) -> Any:
        raise RuntimeError(
            "manydepth.datasets: the manydepth wheel ships no datasets package; umdepth.peers feeds batches to "
            "Trainer.process_batch directly (manydepth_inputs), the Trainer's own loaders hold no data"
        )


def _standin_module(name: str, doc: str, **attrs: Any) -> types.ModuleType:
    module = types.ModuleType(name, doc)
    module.STANDIN = True  # type: ignore[attr-defined]
    for key, value in attrs.items():
        setattr(module, key, value)
    return module


def _missing(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is None
    except (ImportError, ValueError):
        return True


def _require_peer(name: str) -> None:
    if name in peers_missing():
        raise ModuleNotFoundError(
            f"the official {name} is not installed: `make setup` installs the peers extra "
            f"(pip install --no-deps -c constraints.txt {' '.join(PEER_DISTRIBUTIONS)})"
        )


@contextlib.contextmanager
def _thread_env_kept():
    saved = {k: os.environ.get(k) for k in _THREAD_ENV}
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def import_manydepth(name: str = "layers") -> types.ModuleType:
    """Import ``manydepth.<name>`` from the official package, with the stand-ins it needs.

    Args:
        name: submodule, e.g. ``layers``, ``networks``, ``trainer``, ``options``, ``evaluate_depth``.

    Returns:
        The module. The thread variables ManyDepth sets on import (``OMP_NUM_THREADS=1``, ...) are restored.
    """
    _require_peer("manydepth")
    install_torchvision_standin()
    with _thread_env_kept():
        if "tensorboardX" not in sys.modules and _missing("tensorboardX"):
            sys.modules["tensorboardX"] = _standin_module(
                "tensorboardX", _NoOpWriter.__doc__ or "", SummaryWriter=_NoOpWriter
            )
        import manydepth  # noqa: F401  (its __init__ imports layers, networks and the demo, hence torchvision first)

        if "manydepth.datasets" not in sys.modules and _missing("manydepth.datasets"):
            sys.modules["manydepth.datasets"] = _standin_module(
                "manydepth.datasets", _NoDataset.__doc__ or "",
                KITTIRAWDataset=_NoDataset, KITTIOdomDataset=_NoDataset, CityscapesPreprocessedDataset=_NoDataset,
                CityscapesEvalDataset=_NoDataset,
            )  # fmt: skip
        return importlib.import_module(f"manydepth.{name}")


def monodepth2_module(name: str = "layers") -> types.ModuleType:
    """A top-level module of the official ``monodepth2`` wheel, loaded from its file under a private name.

    Only modules whose own imports resolve without monodepth2's other top-level modules work this way
    (``layers``, ``kitti_utils``); monodepth2's ``trainer`` and ``evaluate_depth`` import its missing
    ``datasets`` package and IPython.

    Args:
        name: module name inside the wheel (``layers`` is ``layers.py`` at the top of site-packages).

    Returns:
        The module, cached as ``sys.modules["umdepth_peer_monodepth2_<name>"]``.
    """
    _require_peer("monodepth2")
    key = f"umdepth_peer_monodepth2_{name}"
    if key in sys.modules:
        return sys.modules[key]
    dist = importlib.metadata.distribution("monodepth2")
    files = {str(f) for f in (dist.files or ())}
    if f"{name}.py" not in files:
        top_level = sorted(f for f in files if f.endswith(".py") and "/" not in f)
        raise ModuleNotFoundError(
            f"monodepth2 {dist.version}: the wheel has no top-level module {name}.py (it has {top_level})"
        )
    path = Path(str(dist.locate_file(f"{name}.py")))
    spec = importlib.util.spec_from_file_location(key, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    install_torchvision_standin()
    sys.modules[key] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[key]
        raise
    return module


def build_manydepth_trainer(
    height: int,
    width: int,
    batch_size: int,
    workdir: str | os.PathLike[str],
    *,
    options: Sequence[str] = (),
    quiet: bool = True,
    cuda: bool = False,
) -> Any:
    """ManyDepth's ``Trainer`` at its default options, on the CPU (or the GPU), from scratch, without data.

    ``Trainer.__init__`` runs unchanged: it reads ``splits/<split>/{train,val}_files.txt`` relative to the
    working directory (written here, ``batch_size`` placeholder lines each), builds its dataset objects
    (:class:`_NoDataset` when the wheel's ``datasets`` package is missing, as it is in 1.0.0) and writes
    its options and logs under ``workdir``. Options changed from ManyDepth's defaults: ``--no_cuda`` (unless
    ``cuda``), ``--weights_init scratch`` (ImageNet weights cannot be fetched), ``--num_workers 0``, the size
    and the paths, then ``options``.

    Args:
        height, width, batch_size: the training size (multiples of 32).
        workdir: a directory for the split files, options and (stand-in) logs.
        options: further ManyDepth command-line options, e.g. ``("--no_matching_augmentation",)``.
        quiet: swallow what the constructor prints (a worker's stdout may be a protocol pipe).
        cuda: build it on ManyDepth's default device, the GPU (its ``process_batch`` moves the inputs there).

    Returns:
        The ``manydepth.trainer.Trainer``, its models in train mode.
    """
    if cuda and not torch.cuda.is_available():
        raise RuntimeError("build_manydepth_trainer: cuda=True, but torch sees no CUDA device")
    trainer_mod = import_manydepth("trainer")
    options_mod = import_manydepth("options")
    work = Path(workdir).resolve()
    args = [
        "--height",
        str(height),
        "--width",
        str(width),
        "--batch_size",
        str(batch_size),
        *(() if cuda else ("--no_cuda",)),
        "--weights_init",
        "scratch",
        "--num_workers",
        "0",
        "--data_path",
        str(work / "data"),
        "--log_dir",
        str(work / "log"),
        *options,
    ]
    opt = options_mod.MonodepthOptions().parser.parse_args(args)
    split = work / "splits" / opt.split
    split.mkdir(parents=True, exist_ok=True)
    for part in ("train", "val"):
        (split / f"{part}_files.txt").write_text("".join(f"placeholder {i} l\n" for i in range(batch_size)))
    sink = io.StringIO() if quiet else sys.stderr
    with contextlib.chdir(work), contextlib.redirect_stdout(sink):
        trainer = trainer_mod.Trainer(opt)
    trainer.set_train()
    return trainer


def manydepth_inputs(
    frames: Mapping[int, Tensor], frames_aug: Mapping[int, Tensor], K: Tensor, scales: Sequence[int] = (0, 1, 2, 3)
) -> dict[Any, Tensor]:
    """A ManyDepth / Monodepth2 input dict from full-resolution frames (what their datasets return, collated).

    Args:
        frames: frame id -> ``(B, 3, H, W)`` image in ``[0, 1]``.
        frames_aug: frame id -> its colour-augmented copy (same shape).
        K: ``(B, 4, 4)`` intrinsics in pixels at ``H x W``.
        scales: the scales ``s`` (resolution / 2**s) to provide.

    Returns:
        ``("color", f, s)``, ``("color_aug", f, s)`` (area-downsampled for ``s > 0``), ``("K", s)`` (rows 0
        and 1 of ``K`` divided by ``2**s``, monodepth2's rule) and ``("inv_K", s)``.
    """
    out: dict[Any, Tensor] = {}
    for f, img in frames.items():
        aug = frames_aug[f]
        h, w = img.shape[-2:]
        for s in scales:
            size = (h // 2**s, w // 2**s)
            out[("color", f, s)] = img if s == 0 else F.interpolate(img, size=size, mode="area")
            out[("color_aug", f, s)] = aug if s == 0 else F.interpolate(aug, size=size, mode="area")
    for s in scales:
        Ks = K.clone()
        Ks[:, :2] /= 2**s
        out[("K", s)] = Ks
        out[("inv_K", s)] = torch.linalg.inv(Ks)
    return out


def manydepth_train_step(trainer: Any, inputs: dict[Any, Tensor]) -> float:
    """One optimiser step of ManyDepth's training loop (the body of its ``run_epoch``, logging aside).

    Returns:
        The total loss.
    """
    outputs, losses = trainer.process_batch(inputs, is_train=True)
    trainer.model_optimizer.zero_grad()
    losses["loss"].backward()
    trainer.model_optimizer.step()
    return float(losses["loss"].detach())
