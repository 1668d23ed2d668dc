"""`gsj prep`'s Beam settings refused in one line before anything is written, and a Dask address
that accepts connections but is no scheduler answered within --dask_connection_timeout."""

import http.server
import threading
import time

import pytest

from gsj.cli import main


@pytest.mark.parametrize("flag, needle", [
    ("--direct_num_wokers=4", "did you mean --direct_num_workers?"),   # misspelt: Beam would drop it
    ("--direct_num_workers=x", "invalid int value: 'x'"),               # a bad value: argparse's usage + exit
    ("--experiments=data_buffer_time_limit_ms=1000", "time-based flushing off"),  # the lossy flush back on
])
def test_bad_beam_option_is_one_line_and_writes_nothing(tmp_path, capsys, flag, needle):
    out = tmp_path / "o"
    rc = main(["prep", "--config", "configs/prep.py:synthetic", "--out", str(out), "--no-progress",
               f"--beam-option={flag}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("gsj prep: error: --beam-option") and needle in err[0]
    assert not out.exists()


def test_known_runner_option_is_accepted():
    from gsj.records.builder import check_beam_options
    check_beam_options(["--runner=DirectRunner", "--direct_num_workers=2", "--direct_running_mode=in_memory",
                        "--experiments=data_buffer_time_limit_ms=0"])


def test_dask_address_that_is_an_http_server_fails_within_the_timeout(tmp_path, capsys):
    pytest.importorskip("distributed")
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        address = f"127.0.0.1:{server.server_address[1]}"
        t0 = time.monotonic()
        rc = main(["prep", "--config", "configs/prep.py:synthetic", "--out", str(tmp_path / "o"), "--no-progress",
                   "--beam-option=--runner=DaskRunner", f"--beam-option=--dask_client_address={address}",
                   "--beam-option=--dask_connection_timeout=2"])
        seconds = time.monotonic() - t0
    finally:
        server.shutdown()
        server.server_close()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert f"--dask_client_address={address}: connected, but nothing answered as a Dask scheduler within 2 s" in err[0]
    assert seconds < 60  # 2 s + the 5 s grace + start-up; before the fix: forever
