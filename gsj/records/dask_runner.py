"""Beam's DaskRunner, made to run a TFDS dataset pipeline (``gsj prep --beam-option=--runner=DaskRunner``).

Beam 2.78's ``apache_beam.runners.dask.dask_runner.DaskRunner`` translates every primitive
transform into a ``dask.bag`` and then computes only the *last* bag it made
(``dask.optimize(list(bags.values())[-1])``). A pipeline with one sink is complete that way; a
TFDS builder's pipeline has one sink per split (``<split>_write/CalculateSplitInfo``), so on
Beam's DaskRunner only the last split (``test``) is written, and TFDS then fails reading the
first split's ``gsj_overconfidence-train.split_info.json`` (No such file or directory).
``GsjDaskRunner`` runs the same translation and computes every sink (every bag no other
transform consumes, as input or side input) in one ``client.compute``: the views a split shares
between its branches (count, largest key, total size, shard assignment) are computed once (a
consumer that reads a side input before its key is in the cluster's memory may compute a view a
second time: seen on a loaded machine, 8 runs for 6; Beam's graph renamed by ``dask.optimize``
ran every view once per consumer), and the shards are byte-identical to the DirectRunner's (``tests/test_dask_prep.py``).

Two more settings differ from Beam's: ``beam.Create`` makes one Dask partition per element
unless ``--dask_npartitions`` / ``--dask_partition_size`` is given (Beam's default packs up to
128 elements into one partition, i.e. all views of a split onto one worker; ``Reshuffle`` is a
no-op on Dask), and the client is closed when the pipeline ends, whatever happens.

Failures, one line each: a scheduler that does not answer within ``--dask_connection_timeout``
seconds (Dask's default: 30), a scheduler without workers for as long (both tested); a worker that
dies while running a task is Dask's
``KilledWorker`` (after ``distributed.scheduler.allowed-failures`` retries on other workers),
which ``gsj.records.prep`` reports with the per-view cache to resume from (tested). The wait
below also gives up when the cluster has had no worker for that long, but a run whose only
(``--no-nanny``) worker died was seen to wait past 300 s instead: not handled.
"""

from __future__ import annotations

import threading
import time

from apache_beam.runners.dask.dask_runner import DaskOptions, DaskRunner, DaskRunnerResult

from gsj.errors import GsjError

DEFAULT_TIMEOUT_S = 30.0


def sink_bags(bags: dict) -> list:
    """The bags of ``bags`` (AppliedPTransform -> dask bag) that no other transform consumes."""
    consumed = set()
    for node in bags:
        consumed.update(i.producer for i in node.inputs)
        consumed.update(si.pvalue.producer for si in node.side_inputs)
    return [b for node, b in bags.items() if node not in consumed and b is not None]


def side_input_bags(bags: dict) -> list:
    """The bags of ``bags`` that some transform reads as a side input (each once)."""
    seen, out = set(), []
    for node in bags:
        for si in node.side_inputs:
            producer = si.pvalue.producer
            if producer in bags and producer not in seen and bags[producer] is not None:
                seen.add(producer)
                out.append(bags[producer])
    return out


def _where(opts: dict) -> str:
    if opts.get("address"):
        return f"--dask_client_address={opts['address']}"
    if opts.get("scheduler_file"):
        return f"--dask_scheduler_file={opts['scheduler_file']}"
    return "a local Dask cluster"


def connect_client(make_client, opts: dict, timeout_s: float, where: str):
    """``make_client(**opts)`` within ``timeout_s`` (plus a grace of 5 s), else one GsjError.

    distributed's own ``timeout`` bounds the TCP connect, not the handshake after it: a port that
    accepts but does not speak Dask's protocol (an HTTP server, the scheduler's dashboard) holds
    ``Client()`` forever. The client is made in a daemon thread and abandoned past the deadline.
    """
    box: dict = {}

    def make():
        try:
            box["client"] = make_client(**opts)
        except BaseException as e:  # handed to the caller below
            box["error"] = e

    t = threading.Thread(target=make, name="gsj-dask-connect", daemon=True)
    t.start()
    t.join(timeout_s + 5.0)
    if t.is_alive():
        raise GsjError(f"{where}: connected, but nothing answered as a Dask scheduler within {timeout_s:g} s "
                       "(is it the scheduler's port, not its dashboard or another server?); give the address "
                       "`dask scheduler` prints (tcp://HOST:8786 by default)")
    e = box.get("error")
    if isinstance(e, (OSError, TimeoutError)):
        raise GsjError(f"{where}: no Dask scheduler answered within {timeout_s:g} s ({str(e).splitlines()[0]}); "
                       "start one (`dask scheduler`, then `dask worker ADDRESS`) or fix the address") from e
    if e is not None:
        raise e
    return box["client"]


class GsjDaskRunner(DaskRunner):
    """``DaskRunner`` computing every sink of the pipeline (see the module docstring)."""

    def run_pipeline(self, pipeline, options):
        import dask.distributed as ddist
        from apache_beam.runners.dask.overrides import dask_overrides

        opts = options.view_as(DaskOptions).get_all_options(drop_default=True, current_only=True)
        bag_kwargs = DaskOptions._extract_bag_kwargs(opts) or dict(partition_size=1)
        lazy_side_inputs = opts.pop("lazy_side_inputs", False)
        timeout = opts.get("timeout")
        timeout_s = float(timeout) if isinstance(timeout, (int, float)) else DEFAULT_TIMEOUT_S
        opts["timeout"] = timeout_s
        where = _where(opts)
        client = connect_client(ddist.Client, opts, timeout_s, where)
        try:
            try:
                client.wait_for_workers(1, timeout=timeout_s)
            except (OSError, TimeoutError) as e:
                raise GsjError(f"{where}: the Dask scheduler has no workers (waited {timeout_s:g} s); "
                               "start some (`dask worker ADDRESS`)") from e
            pipeline.replace_all(dask_overrides())
            visitor = self.to_dask_bag_visitor(bag_kwargs, lazy_side_inputs)
            pipeline.visit(visitor)
            # Not dask.optimize'd: a side input is computed inside its consumer's tasks by key
            # (DaskBagWindowedIterator); with the graph's own keys, held by these futures, it is
            # found in the cluster's memory instead of being computed again from the views.
            futures = client.compute(sink_bags(visitor.bags) + side_input_bags(visitor.bags))
        except BaseException:
            client.close()
            raise
        return GsjDaskRunnerResult(client, futures, where=where, no_workers_timeout_s=timeout_s)


class GsjDaskRunnerResult(DaskRunnerResult):
    """Waits for every sink; fails when no worker is left for ``no_workers_timeout_s``; closes the client."""

    def __init__(self, client, futures, *, where: str, no_workers_timeout_s: float):
        super().__init__(client, futures)
        self.where, self.no_workers_timeout_s = where, no_workers_timeout_s

    def wait_until_finish(self, duration=None) -> str:
        import dask.distributed as ddist
        from apache_beam.runners.runner import PipelineState

        try:
            alone_since = None
            while True:
                pending = [f for f in self.futures if not f.done()]
                if not pending or any(f.status == "error" for f in self.futures):
                    break
                try:
                    ddist.wait(pending, timeout=1.0, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    pass
                if self.client.scheduler_info(n_workers=-1)["workers"]:
                    alone_since = None
                elif alone_since is None:
                    alone_since = time.monotonic()
                elif time.monotonic() - alone_since > self.no_workers_timeout_s:
                    raise GsjError(f"{self.where}: the Dask cluster lost all its workers and none came back "
                                   f"within {self.no_workers_timeout_s:g} s; start workers and rerun the same "
                                   "command (finished work is read from its cache)")
            for f in self.futures:
                f.result()  # raises the first task's error here, in the client
            self._state = PipelineState.DONE
        except BaseException:
            self._state = PipelineState.FAILED
            for f in self.futures:
                f.cancel()
            raise
        finally:
            self.client.close()
        return self._state
