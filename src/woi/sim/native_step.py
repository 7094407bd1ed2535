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
def _load_or_reason() -> ctypes.CDLL | NativeUnavailable:
    # A failure is remembered too: each backend built in this process does not try to compile again.
    try:
        return _build_and_load()
    except NativeUnavailable as e:
        return e
    except OSError as e:   # an unwritable cache, a library that does not load
        return NativeUnavailable(f"{type(e).__name__}: {e}")


def load_library() -> ctypes.CDLL:
    """The stepper library, built on first use (once per mujoco version and source); `NativeUnavailable`
    says why where it cannot be."""
    lib = _load_or_reason()
    if isinstance(lib, NativeUnavailable):
        raise lib
    return lib


def _build_and_load() -> ctypes.CDLL:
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
    `sens_out` (N, nsensordata): C-contiguous float64 arrays owned by the caller."""

    def __init__(self, models: list[mujoco.MjModel], nthread: int, chunk_size: int = 1) -> None:
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        self._lib = load_library()
        self.models = tuple(models)     # kept alive (and fixed): the pointer array below refers to them
        self.nthread = max(1, nthread)
        self.chunk_size = chunk_size
        m, n = models[0], len(models)
        self._shapes = {"state0": (n, mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)),
                        "ctrl": (n, None, m.nu), "sens_out": (n, m.nsensordata)}
        self._shapes["state_out"] = self._shapes["state0"]
        self.datas = [mujoco.MjData(m) for _ in range(self.nthread)]
        self._model_ptrs = (ctypes.c_void_p * n)(*[x._address for x in models])
        self._data_ptrs = (ctypes.c_void_p * self.nthread)(*[d._address for d in self.datas])
        self._pool = self._lib.woi_pool_create(self.nthread)
        if not self._pool:
            raise NativeUnavailable("woi_pool_create failed (out of memory)")

    def check_buffers(self, **arrays: np.ndarray) -> None:
        # The C loop trusts these: a wrong one would be read or written out of bounds.
        for name, a in arrays.items():
            shape = self._shapes[name]
            if (not isinstance(a, np.ndarray) or a.dtype != np.float64 or not a.flags.c_contiguous
                    or a.ndim != len(shape) or any(want not in (None, got) for want, got in zip(shape, a.shape))):
                raise ValueError(f"{name} must be a C-contiguous float64 array of shape "
                                 f"{tuple('nstep' if x is None else x for x in shape)}, got "
                                 f"{getattr(a, 'dtype', type(a).__name__)} {getattr(a, 'shape', '')}")

    def step(self, state0: np.ndarray, ctrl: np.ndarray, state_out: np.ndarray, sens_out: np.ndarray) -> None:
        self.check_buffers(state0=state0, ctrl=ctrl, state_out=state_out, sens_out=sens_out)
        if ctrl.shape[1] < 1:
            raise ValueError("ctrl must hold at least one substep")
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
