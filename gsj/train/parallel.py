"""Data parallelism: a Mesh + NamedSharding over devices (``jit``) and ``pmap`` helpers.

``jit`` mode: one 1-D mesh axis ``"data"`` over all devices (every host's local devices in a
multi-host run); the batch is sharded along its leading axis, built from host-local numpy
shards with ``jax.make_array_from_process_local_data``; the state is replicated.
``pmap`` mode: the state is replicated along a leading device axis with
``flax.jax_utils.replicate`` and the batch reshaped to ``(n_local_devices, B / n, ...)``.
"""

from __future__ import annotations

import ast
import json
import os
import sys
import threading
import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from gsj.commands import COMMANDS
from gsj.errors import GsjError, require_memory

DATA_AXIS = "data"


DISTRIBUTED_KEYS = ("coordinator_address", "num_processes", "process_id", "local_device_ids",
                    "initialization_timeout", "cluster_detection_method")


def distributed_settings(value, where: str = "config key distributed") -> dict | None:
    """The keyword arguments of ``jax.distributed.initialize`` that ``value`` asks for, or None.

    value: False / None / "false" (one process), True / "true" (auto-detect a SLURM / TPU /
    Open MPI cluster), or a dict (or its Python-literal / JSON text, as a command line passes
    it) with keys of ``DISTRIBUTED_KEYS``, e.g. ``{"coordinator_address": "10.0.0.1:1234",
    "num_processes": 2, "process_id": 0}``; ``initialization_timeout`` (seconds, default 300)
    bounds how long the processes wait for each other. GsjError on anything else.
    """
    if value is None or value is False:
        return None
    if isinstance(value, str):
        text = value.strip()
        low = text.lower()
        if low in ("", "0", "false", "no", "off", "none"):
            return None
        if low in ("1", "true", "yes", "on"):
            return {}
        try:
            value = json.loads(text)
        except ValueError:
            value = None
        try:
            value = ast.literal_eval(text) if value is None else value
        except (ValueError, SyntaxError):
            raise GsjError(f"{where}={text!r}: expected true/false or a dict such as "
                           "{'coordinator_address': 'HOST:PORT', 'num_processes': 2, 'process_id': 0}") from None
        return distributed_settings(value, where)
    if value is True:
        return {}
    if hasattr(value, "to_dict"):
        value = value.to_dict()
    if not isinstance(value, dict):
        raise GsjError(f"{where}={value!r}: expected true/false or a dict with keys {', '.join(DISTRIBUTED_KEYS)}")
    unknown = sorted(set(value) - set(DISTRIBUTED_KEYS))
    if unknown:
        raise GsjError(f"{where}: unknown keys {unknown}; known: {', '.join(DISTRIBUTED_KEYS)}")
    kw = {k: v for k, v in value.items() if v not in (None, "", -1)}
    for key in ("num_processes", "process_id", "initialization_timeout"):
        if key in kw and (isinstance(kw[key], bool) or not isinstance(kw[key], int) or kw[key] < 0
                          or (key != "process_id" and kw[key] == 0)):
            raise GsjError(f"{where}: {key}={kw[key]!r} must be a {'non-negative' if key == 'process_id' else 'positive'}"
                           " integer")
    if "num_processes" in kw:
        check_num_processes(kw["num_processes"], where)
    if "num_processes" in kw and "process_id" in kw and kw["process_id"] >= kw["num_processes"]:
        raise GsjError(f"{where}: process_id={kw['process_id']} must be < num_processes={kw['num_processes']}")
    address = kw.get("coordinator_address")
    if address is not None:
        host, _, port = str(address).rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise GsjError(f"{where}: coordinator_address={address!r}: expected HOST:PORT (process 0's host and a "
                           "free port, e.g. 127.0.0.1:12345)")
    return kw


# jax.distributed.initialize on process 0 registers every process with its coordinator up front:
# ~250 bytes each (measured, jax 0.10: 248 MB for 10**6), allocated while the call holds the
# interpreter lock, so no Python thread (the watchdog) runs until it is done (10**7: 3 s; 10**9:
# 250 GB, the machine swaps). A count is refused first when that state cannot fit, and beyond
# MAX_PROCESSES (more hosts than any JAX cluster; 10**6 registers in well under a second).
COORDINATOR_BYTES_PER_PROCESS = 256
MAX_PROCESSES = 1 << 20


def check_num_processes(n: int, where: str = "config key distributed") -> None:
    """GsjError when ``n`` processes cannot be registered by a coordinator on this machine."""
    require_memory(COORDINATOR_BYTES_PER_PROCESS * int(n),
                   f"{where}: num_processes={n}: the coordinator's state for every process",
                   "give the number of processes you start")
    if int(n) > MAX_PROCESSES:
        raise GsjError(f"{where}: num_processes={n} is more than {MAX_PROCESSES:,}, more hosts than any JAX "
                       "cluster; give the number of processes you start")


def check_process_batch(global_batch: int, num_processes: int, where: str = "config.batch_size") -> None:
    """GsjError unless the global batch splits evenly over the processes (each feeds its share)."""
    if int(num_processes) > 1 and int(global_batch) % int(num_processes):
        raise GsjError(f"{where}={global_batch} does not split over {num_processes} processes (each process feeds "
                       f"batch_size / num_processes rows); use a multiple of {num_processes}")


# The backstop: a tiny child process that waits on a pipe from this one. A byte or EOF (this
# process cancelled the watchdog, or ended) lets it go quietly; silence past the deadline makes it
# print the line and SIGKILL this process. It runs when this process cannot: a C++ call holding
# the interpreter lock (JAX's coordinator registering a huge num_processes) starves every Python
# thread, the in-process timer included.
_BACKSTOP = r"""
import os, select, signal, sys
if select.select([sys.stdin.fileno()], [], [], float(sys.argv[1]))[0]:
    sys.exit(0)
os.write(2, sys.argv[3].encode("utf-8", "replace") + b" (the process did not respond; killed)\n")
try:
    os.kill(int(sys.argv[2]), signal.SIGKILL)
except OSError:
    pass
"""
BACKSTOP_GRACE_S = 5.0


class _Watchdog:
    """``_watchdog``'s result: ``cancel()`` stops the timer and the backstop."""

    def __init__(self, timer: threading.Timer, backstop):
        self.timer, self.backstop = timer, backstop

    def cancel(self) -> None:
        self.timer.cancel()
        if self.backstop is not None:
            import subprocess
            try:
                self.backstop.stdin.close()   # EOF: the backstop exits without a word
                self.backstop.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                pass
            self.backstop = None


def _prog() -> str:
    """The CLI's own prefix ("gsj train: error: ..."), when a gsj command runs."""
    return f"gsj {sys.argv[1]}" if len(sys.argv) > 1 and sys.argv[1] in COMMANDS else "gsj"


def _watchdog(seconds: float, message: str, *, backstop_grace: float | None = BACKSTOP_GRACE_S) -> _Watchdog:
    """A timer that prints ``message`` as one line and exits 2 unless cancelled in time.

    jax.distributed.initialize blocks in C++ and, at its own deadline, kills the process with
    a fatal log and a stack trace; no Python exception can be caught. This fires first. While
    that C++ call holds the interpreter lock no Python thread runs, so ``backstop_grace``
    seconds after the deadline a child process (``_BACKSTOP``) prints the line and kills this
    one (exit status 137, not 2: the in-process timer could not run); None: no backstop.
    """
    line = f"{_prog()}: error: {message}"

    def fire():
        sys.stdout.flush()
        sys.stderr.write(line + "\n")
        sys.stderr.flush()
        os._exit(2)
    timer = threading.Timer(seconds, fire)
    timer.daemon = True
    backstop = None
    if backstop_grace is not None:
        import subprocess
        try:
            backstop = subprocess.Popen(
                [sys.executable, "-S", "-c", _BACKSTOP, str(float(seconds) + float(backstop_grace)), str(os.getpid()),
                 line], stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, close_fds=True)
        except OSError:   # no process to spare: the in-process timer alone
            backstop = None
    timer.start()
    return _Watchdog(timer, backstop)


def maybe_initialize_distributed(cfg_distributed, *, global_batch: int | None = None,
                                 where: str = "config key distributed") -> None:
    """Calls ``jax.distributed.initialize`` when ``cfg_distributed`` asks for it (see ``distributed_settings``).

    Before any JAX computation. On CPU the cross-process collectives are gloo's
    (``jax_cpu_collectives_implementation``, set unless the user chose one). ``global_batch``:
    checked against ``num_processes`` before anything starts. A coordinator or peer that does
    not answer within ``initialization_timeout`` seconds is one line and exit 2 (not a hang,
    not JAX's fatal stack trace). A second call in the same process does nothing.
    """
    kw = distributed_settings(cfg_distributed, where)
    if kw is None:
        return
    if global_batch is not None and "num_processes" in kw:
        check_process_batch(global_batch, kw["num_processes"])
    if jax.distributed.is_initialized():
        return
    if not jax.config.jax_cpu_collectives_implementation:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    timeout = int(kw.pop("initialization_timeout", 300))
    address = kw.get("coordinator_address", "the auto-detected coordinator")
    if kw.get("process_id", None) == 0:
        what = (f"{kw.get('num_processes', '?')} processes did not all connect to the coordinator at {address} "
                f"(this host, process 0)")
    else:
        what = f"the JAX coordinator at {address} (process 0) did not answer"
    timer = _watchdog(timeout, f"{what} within {timeout} s ({where}, initialization_timeout); start every process "
                               "with the same coordinator_address and num_processes, or raise the timeout")
    try:
        # JAX's own deadline later than the watchdog's, so the one-line message wins the race.
        jax.distributed.initialize(initialization_timeout=timeout + 30, **kw)
        jax.devices()  # the backend's topology exchange is the last step that waits for the peers
    except (ValueError, TypeError, RuntimeError) as e:
        raise GsjError(f"{where}: jax.distributed.initialize failed: {e}") from e
    finally:
        timer.cancel()


def process_rows(per_process_batch: int, process_index: int | None = None, process_count: int | None = None):
    """(per_process_batch,) int32: the rows this process feeds, as rows of the one-process global batch.

    The loaders give process p the stream elements p, p + n, p + 2n, ... (n processes), so its
    local row r of a step is row r * n + p of the same step on one process; the step keys its
    per-example randomness (dropout) by that row, so any process count draws the same masks.
    """
    p = jax.process_index() if process_index is None else int(process_index)
    n = jax.process_count() if process_count is None else int(process_count)
    return (np.arange(int(per_process_batch), dtype=np.int32) * n + p).astype(np.int32)


def process_block(rows, process_index: int | None = None, process_count: int | None = None):
    """This process's contiguous block of a global batch's ``rows`` (the rows its devices hold).

    ``jax.make_array_from_process_local_data`` lays the processes' local batches out in
    process order, so feeding block p from process p rebuilds the one-process global batch.
    """
    p = jax.process_index() if process_index is None else int(process_index)
    n = jax.process_count() if process_count is None else int(process_count)
    rows = np.asarray(rows)
    check_process_batch(len(rows), n, "batch size")
    k = len(rows) // n
    return rows[p * k:(p + 1) * k]


def is_main_process() -> bool:
    """Process 0 writes metrics, config files and merged outputs."""
    return jax.process_index() == 0


def make_mesh(devices=None) -> Mesh:
    """A 1-D mesh with axis ``"data"`` over ``devices`` (default: all devices of all hosts)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (DATA_AXIS,))


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (batch) axis split over ``"data"``; the rest replicated."""
    return NamedSharding(mesh, P(DATA_AXIS))


def replicated_sharding(mesh: Mesh) -> NamedSharding:
    """Every device holds the whole array."""
    return NamedSharding(mesh, P())


def check_batch_size(global_batch: int, n_devices: int, where: str = "config.batch_size") -> None:
    """GsjError unless the batch splits evenly over the devices."""
    if global_batch % n_devices:
        raise GsjError(f"{where}={global_batch} does not split over {n_devices} devices; "
                       f"use a multiple of {n_devices}")


def shard_batch(batch: dict, mesh: Mesh) -> dict:
    """Host-local numpy batch (this process's rows) -> global jax.Arrays sharded over ``"data"``.

    One process: the local batch is the global one, placed with one ``jax.device_put`` of the
    whole tree (the same arrays as ``make_array_from_process_local_data`` per leaf, about 1/8 of
    its host time on a supervisor batch of 7 arrays: a step's put went from ~8.7 ms to ~1 ms).
    """
    sharding = batch_sharding(mesh)
    if jax.process_count() == 1:
        return jax.device_put(jax.tree_util.tree_map(np.asarray, batch), sharding)
    return jax.tree_util.tree_map(
        lambda x: jax.make_array_from_process_local_data(sharding, np.asarray(x)), batch)


def replicate_state(state, mesh: Mesh):
    """Places every leaf of ``state`` fully replicated on the mesh."""
    sharding = replicated_sharding(mesh)
    return jax.tree_util.tree_map(lambda x: jax.device_put(x, sharding), state)


def state_shardings(state, mesh: Mesh):
    """A pytree of replicated shardings matching ``state`` (for ``jax.jit`` in/out shardings)."""
    sharding = replicated_sharding(mesh)
    return jax.tree_util.tree_map(lambda _: sharding, state)


# ----------------------------------------------------------------------------- pmap helpers

def pmap_replicate(state, devices=None):
    """State -> leading axis of ``len(devices)`` copies (``flax.jax_utils.replicate``)."""
    from flax import jax_utils
    return jax_utils.replicate(state, devices=devices)


def pmap_unreplicate(state):
    """The first device's copy of a pmap-replicated state."""
    from flax import jax_utils
    return jax_utils.unreplicate(state)


def pmap_split_batch(batch: dict, n_devices: int | None = None) -> dict:
    """(B, ...) numpy arrays -> (n_devices, B / n_devices, ...), the layout ``jax.pmap`` maps over."""
    n = jax.local_device_count() if n_devices is None else n_devices
    def one(x):
        x = np.asarray(x)
        check_batch_size(x.shape[0], n, "batch size")
        return x.reshape((n, x.shape[0] // n) + x.shape[1:])
    return jax.tree_util.tree_map(one, batch)


def to_host(tree):
    """Pulls a pytree to numpy (use only on log steps: it waits for the device)."""
    return jax.tree_util.tree_map(np.asarray, jax.device_get(tree))
