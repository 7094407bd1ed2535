"""The native batch stepper (`batch_step.c`): one control step of N per-env MjModels on a thread pool.

Why not `mujoco.rollout`: stepped one control step per call, rollout reads every env's model cold from
the cache, and with the cpu preset's 2 substeps per control step that costs ~15-20 % of the physics; this
loop prefetches the next env's model while the current one steps (benchmarks/README.md, session 24).
The physics calls and their order are rollout's, so its states are bit-identical to rollout's.

The C file is compiled on first use with the machine's C compiler against the *installed* mujoco's
headers and library (an mjModel's layout changes between MuJoCo releases, so it cannot be built once for
all), and cached under `~/.cache/woi/native` (`WOI_CACHE_DIR` moves it). Where that is not possible
(no compiler, Windows) `load_library` raises `NativeUnavailable` and the backend steps with rollout.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import mujoco
import numpy as np

SOURCE = Path(__file__).with_name("batch_step.c")


class NativeUnavailable(RuntimeError):
    """The native stepper cannot be built or loaded on this machine (the message says why)."""


def cache_dir() -> Path:
    return Path(os.environ.get("WOI_CACHE_DIR") or Path.home() / ".cache" / "woi") / "native"


def _mujoco_library() -> Path:
    root = Path(mujoco.__file__).parent
    names = sorted(root.glob("libmujoco.so*")) + sorted(root.glob("libmujoco*.dylib"))
    if not names:
        raise NativeUnavailable(f"no libmujoco shared library next to {mujoco.__file__}")
    return names[0]


@functools.lru_cache(maxsize=1)
def load_library() -> ctypes.CDLL:
    """Build (once per mujoco version and source) and load the stepper library."""
    if platform.system() not in ("Linux", "Darwin"):
        raise NativeUnavailable(f"the native stepper is built for Linux and macOS, not {platform.system()}")
    compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    mj_lib = _mujoco_library()
    include = Path(mujoco.__file__).parent / "include"
    source = SOURCE.read_bytes()
    key = hashlib.sha256(source + f"{mujoco.__version__}|{mj_lib}|{compiler}".encode()).hexdigest()[:16]
    target = cache_dir() / f"batch_step-{key}.so"
    if not target.exists():
        if compiler is None:
            raise NativeUnavailable("no C compiler found (set CC, or install gcc or clang)")
        target.parent.mkdir(parents=True, exist_ok=True)
        # Build beside the target and rename: concurrent first uses (two trainings, test workers) are safe.
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
        os.close(fd)
        cmd = [compiler, "-O2", "-std=c11", "-shared", "-fPIC", "-pthread", f"-I{include}", str(SOURCE), "-o", tmp,
               str(mj_lib), f"-Wl,-rpath,{mj_lib.parent}"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            os.unlink(tmp)
            raise NativeUnavailable(f"compiling {SOURCE.name} failed ({' '.join(cmd)}):\n{proc.stderr.strip()}")
        os.replace(tmp, target)
    lib = ctypes.CDLL(str(target))
    vp, i = ctypes.c_void_p, ctypes.c_int
    lib.woi_pool_create.argtypes, lib.woi_pool_create.restype = [i], vp
    lib.woi_pool_destroy.argtypes, lib.woi_pool_destroy.restype = [vp], None
    lib.woi_pool_step.argtypes = [vp, vp, vp, i, i, vp, vp, vp, vp, i]
    lib.woi_pool_step.restype = None
    return lib


class NativeStepper:
    """Steps `models` (one MjModel per env, all of one size) with `nthread` threads, the caller's included.

    `step` reads each env's FULLPHYSICS state from `state0` (N, nstate) and its controls from `ctrl`
    (N, nstep, nu), and writes the state and sensordata after the last substep to `state_out` and
    `sens_out`: float64, C-contiguous, owned by the caller (checked once here, not per call)."""

    def __init__(self, models: list[mujoco.MjModel], nthread: int, chunk_size: int = 1) -> None:
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        self._lib = load_library()
        self.models = models            # kept alive: the pointer array below refers to them
        self.nthread = max(1, nthread)
        self.chunk_size = chunk_size
        self.datas = [mujoco.MjData(models[0]) for _ in range(self.nthread)]
        self._model_ptrs = (ctypes.c_void_p * len(models))(*[m._address for m in models])
        self._data_ptrs = (ctypes.c_void_p * self.nthread)(*[d._address for d in self.datas])
        self._pool = self._lib.woi_pool_create(self.nthread)
        if not self._pool:
            raise NativeUnavailable("woi_pool_create failed (out of memory)")

    @staticmethod
    def _check(name: str, a: np.ndarray, shape: tuple[int, ...]) -> None:
        if a.dtype != np.float64 or not a.flags.c_contiguous or a.shape != shape:
            raise ValueError(f"{name} must be C-contiguous float64 of shape {shape}, "
                             f"got {a.dtype} {a.shape} (contiguous={a.flags.c_contiguous})")

    def check_buffers(self, state0, ctrl, state_out, sens_out) -> None:
        m, n = self.models[0], len(self.models)
        nstate = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._check("state0", state0, (n, nstate))
        self._check("ctrl", ctrl, (n, ctrl.shape[1] if ctrl.ndim == 3 else -1, m.nu))
        self._check("state_out", state_out, (n, nstate))
        self._check("sens_out", sens_out, (n, m.nsensordata))

    def step(self, state0: np.ndarray, ctrl: np.ndarray, state_out: np.ndarray, sens_out: np.ndarray) -> None:
        # ctypes releases the GIL for the call: other Python threads run while the physics steps.
        self._lib.woi_pool_step(self._pool, self._model_ptrs, self._data_ptrs, len(self.models), ctrl.shape[1],
                                state0.ctypes.data, ctrl.ctypes.data, state_out.ctypes.data, sens_out.ctypes.data,
                                self.chunk_size)

    def close(self) -> None:
        if getattr(self, "_pool", None):
            self._lib.woi_pool_destroy(self._pool)
            self._pool = None

    def __del__(self) -> None:
        self.close()
