"""Running Apache Beam pipelines locally, the way every gsj pipeline (prep, world-labels) runs them.

- ``FnApiDirectRunner``: Beam's DirectRunner for a batch pipeline without its Prism detour (Prism
  downloads a binary at run time; offline it fails and leaves ``beam-temp*`` / ``tmp*`` in TMPDIR),
  run with time-based data-plane flushing off (``no_time_flush``).
- ``no_time_flush``: in Beam 2.78 the FnApiRunner's time-flushed streams lose elements under load
  (experiments/beam-flush-race/README.md): the flush is ``callback(self.get()); self._clear()`` on a
  timer thread while the writer keeps writing without a lock.
- ``check_beam_options``: ``--beam-option`` flags parsed as Beam parses them, before anything is
  written: a bad value, an unknown runner, a misspelt option (Beam drops those with a log line) or
  the time-flush experiment is one GsjError.

Where Beam reads the flush setting: the runner side's streams take
``worker_handlers.DATA_BUFFER_TIME_LIMIT_MS`` (1000) when the FnApiRunner builds its gRPC servers
(``GrpcServer`` -> ``BeamFnDataServicer(DATA_BUFFER_TIME_LIMIT_MS)``); multi_threading's in-process
workers take ``config.get('data_buffer_time_limit_ms') or`` the same global; multi_processing's worker
processes take ``--experiments=data_buffer_time_limit_ms=N`` (``sdk_worker_main``; default 0, off).
With the global at 0 and no such experiment, every stream is a SizeBasedBufferingClosableOutputStream,
flushed only by its own writing thread (every 10 MB and at close).
"""

from __future__ import annotations

import difflib
import threading

from gsj.errors import GsjError

_TIME_FLUSH_LOCK = threading.Lock()


class no_time_flush:
    """Context manager: Beam's ``worker_handlers.DATA_BUFFER_TIME_LIMIT_MS`` at 0 inside, restored after.

    One run at a time holds it (a lock), so two runs in one process cannot restore each other's value.
    """

    def __enter__(self):
        from apache_beam.runners.portability.fn_api_runner import worker_handlers
        _TIME_FLUSH_LOCK.acquire()
        self._module, self._saved = worker_handlers, worker_handlers.DATA_BUFFER_TIME_LIMIT_MS
        worker_handlers.DATA_BUFFER_TIME_LIMIT_MS = 0
        return self

    def __exit__(self, *exc):
        self._module.DATA_BUFFER_TIME_LIMIT_MS = self._saved
        _TIME_FLUSH_LOCK.release()
        return False


def _runner_base():
    from apache_beam.runners.runner import PipelineRunner
    return PipelineRunner


class FnApiDirectRunner(_runner_base()):
    """Beam's DirectRunner for a batch pipeline: its FnApiRunner run directly (pipeline options
    handed to the workers as the DirectRunner hands them: direct_running_mode, direct_num_workers,
    the harness log level), inside ``no_time_flush``."""

    def run_pipeline(self, pipeline, options):
        from apache_beam.portability.api import beam_provision_api_pb2
        from apache_beam.runners.portability.fn_api_runner import fn_runner
        from apache_beam.runners.portability.portable_runner import JobServiceHandle
        refuse_time_flush_experiment(options)
        encoded = JobServiceHandle.encode_pipeline_options(options.get_all_options())
        info = fn_runner.ExtendedProvisionInfo(beam_provision_api_pb2.ProvisionInfo(pipeline_options=encoded))
        with no_time_flush():  # looked up at call time: a test can take the fix out (monkeypatch)
            # run_pipeline waits for the result: every stream of the run is made (and closed) inside.
            return fn_runner.FnApiRunner(provision_info=info).run_pipeline(pipeline, options)


DIRECT_RUNNER_NAMES = (None, "", "DirectRunner", "SwitchingDirectRunner", "FnApiRunner")
DASK_RUNNER_NAMES = ("DaskRunner", "apache_beam.runners.dask.dask_runner.DaskRunner",
                     "gsj.records.dask_runner.GsjDaskRunner")


def refuse_time_flush_experiment(options) -> None:
    """GsjError for ``--experiments=data_buffer_time_limit_ms=N`` with N > 0 (it turns the lossy
    time-based flush back on in the workers)."""
    from apache_beam.options.pipeline_options import DebugOptions
    for exp in options.view_as(DebugOptions).experiments or []:
        name, _, value = str(exp).partition("=")
        if name == "data_buffer_time_limit_ms" and value.strip() not in ("", "0"):
            raise GsjError(f"--beam-option=--experiments={exp}: gsj runs Beam's FnApiRunner with time-based "
                           "flushing off (in Beam 2.78 it loses records under load; see docs/prep.md, lost "
                           "records); drop this experiment")


def check_beam_options(flags, where: str = "--beam-option") -> dict:
    """Parses Beam flags as ``PipelineOptions.get_all_options`` does; returns them as a dict.

    GsjError (one line) for a value Beam cannot parse (``--direct_num_workers=x``), a runner Beam
    cannot create (its module is imported, so its own options count as known), an option no
    options class knows (misspelt: Beam itself would drop it with a log line), and the
    time-flush experiment.
    """
    from apache_beam.options import pipeline_options as po

    flags = [str(f) for f in flags]

    class Parser(po._BeamArgumentParser):  # Beam's own parser, its errors raised as one line
        def error(self, message):
            raise GsjError(f"{where}: {message} (given: {' '.join(flags)}); check the flag's value")

    def parse():
        parser = Parser(allow_abbrev=False)
        for cls in {str(c): c for c in po.PipelineOptions.__subclasses__()}.values():
            cls._add_argparse_args(parser)
        known, unknown = parser.parse_known_args(flags)
        return parser, known, unknown

    parser, known, unknown = parse()
    runner = getattr(known, "runner", None)
    if runner in DASK_RUNNER_NAMES:  # gsj's own Dask runner (gsj.records.dask_runner); Beam's name list lacks it
        try:
            import apache_beam.runners.dask.dask_runner  # noqa: F401  registers DaskOptions
        except ImportError as e:
            raise GsjError(f"{where} --runner={runner} needs dask and distributed ({e}); install them with "
                           "pip install 'gsj[dask]'") from None
        parser, known, unknown = parse()
    elif runner not in DIRECT_RUNNER_NAMES:
        from apache_beam.runners.runner import create_runner
        try:
            create_runner(runner)  # imports the runner's module, so its own options are registered
        except ImportError as e:
            raise GsjError(f"{where} --runner={runner}: {str(e).splitlines()[0]}; install the runner's extra "
                           "(for Dask: pip install 'gsj[dask]')") from None
        except ValueError as e:  # "Unexpected pipeline runner: ..."
            raise GsjError(f"{where} --runner={runner}: {str(e).splitlines()[0]}; use DirectRunner (the default), "
                           "DaskRunner or a runner Beam names, e.g. FlinkRunner, SparkRunner, PortableRunner") from None
        parser, known, unknown = parse()
    unknown = [a for a in unknown if a.startswith("-")]
    if unknown:
        options = [o for action in parser._actions for o in action.option_strings]
        close = difflib.get_close_matches(unknown[0].split("=", 1)[0], options, n=1)
        hint = f"did you mean {close[0]}?" if close else "misspelt?"
        raise GsjError(f"{where} {unknown[0]}: not an option Beam knows ({hint}); e.g. "
                       "--beam-option=--direct_num_workers=2 --beam-option=--direct_running_mode=multi_processing")
    refuse_time_flush_experiment(po.PipelineOptions(flags=flags))
    return vars(known)
