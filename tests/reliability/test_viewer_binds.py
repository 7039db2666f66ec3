"""Reliability rows 20, 21 and 22 (viewer side): every bind checks the Host header, a bind
that cannot work fails at once naming the address, a FIFO sidecar never blocks a tab."""

from __future__ import annotations

import http.client
import os
import socket
import threading
import time
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from tests.reliability.helpers import TASK, make_eps
from viewer.catalog import Catalog
from viewer.cli import main as view_main
from viewer.frames import EpisodePool
from viewer.security import GuardStats, OriginPolicy, origin_guarded
from viewer.session import Session


def status_for(port: int, host_header: str) -> int:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.putrequest("GET", "/", skip_host=True)
        conn.putheader("Host", host_header)
        conn.endheaders()
        return conn.getresponse().status
    finally:
        conn.close()


def test_row20_wildcard_bind_still_refuses_hosts_that_are_not_this_server(
    record_figure,
) -> None:
    import viser

    refused, served = [], []
    # The policy of `--host 0.0.0.0 --allow-host robot.lab`, installed by the same guard
    # start_server uses, on a loopback bind (tests expose nothing beyond this machine).
    stats = GuardStats()
    with origin_guarded(OriginPolicy.for_bind("0.0.0.0", ["robot.lab"]), stats):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    assert stats.installed >= 1
    try:
        port = server.get_port()
        for host in ("evil.example", "203.0.113.7", "localhost.evil.example", "robot.lab.evil"):
            code = status_for(port, f"{host}:{port}")
            assert code == 403, host
            refused.append(host)
        for host in ("127.0.0.1", "localhost", socket.gethostname(), "robot.lab"):
            code = status_for(port, f"{host}:{port}")
            assert code == 200, host
            served.append(host)
        assert status_for(port, f"127.0.0.1:{port + 1}") == 403  # another port
    finally:
        server.stop()
    assert stats.refused == len(refused) + 1
    record_figure(
        20,
        "the policy of bpp-view --host 0.0.0.0 --allow-host robot.lab, HTTP requests by Host",
        f"{len(refused) + 1}/{len(refused) + 1} foreign Hosts refused with 403 "
        f"({', '.join(refused)}, another port); {len(served)}/{len(served)} of this "
        "server's names served (127.0.0.1, localhost, the host name, the --allow-host name)",
    )


def _write_catalog(tmp_path: Path) -> Path:
    root = tmp_path / "eps"
    make_eps(root, 1)
    return root


@pytest.mark.parametrize(
    ("host", "expect"),
    [
        ("203.0.113.7", "not an address of this machine"),
        ("127.0.0.1:8080", "--host 127.0.0.1 --port 8080"),
        ("300.1.1.1", "cannot resolve"),
    ],
)
def test_row21_a_bind_that_cannot_work_fails_at_once(
    tmp_path: Path, capsys, host: str, expect: str, record_figure
) -> None:
    root = _write_catalog(tmp_path)
    out: list[int] = []
    t0 = time.monotonic()
    th = threading.Thread(
        target=lambda: out.append(view_main([str(root), "--task", TASK, "--host", host])),
        daemon=True,
    )
    th.start()
    th.join(30)
    took = time.monotonic() - t0
    assert out == [1], "bpp-view did not return"
    err = capsys.readouterr().err
    assert expect in err and host in err
    assert took < 10
    record_figure(
        21,
        f"bpp-view --host {host}",
        f"exit 1 in {took:.2f} s: {err.strip().splitlines()[-1]!r}",
    )


def test_row22_a_fifo_sidecar_never_blocks_the_viewer(tmp_path: Path, record_figure) -> None:
    root = tmp_path / "eps"
    eps = make_eps(root, 2)
    os.mkfifo(sc.sidecar_path(eps[0], TASK))
    got: list[Session] = []
    t0 = time.monotonic()

    def tab() -> None:
        cat = Catalog([root], TASK)
        s = Session(cat, EpisodePool())
        s.open(next(e for e in cat.entries if e.path.name == eps[0].name))
        got.append(s)

    th = threading.Thread(target=tab, daemon=True)
    th.start()
    th.join(30)
    took = time.monotonic() - t0
    assert got, "the tab blocked on the FIFO"
    assert got[0].sidecar is None and "a FIFO, not a regular file" in got[0].sidecar_error
    record_figure(
        22,
        "FIFO named like a sidecar (bpp-view tab)",
        f"the tab opened in {took:.2f} s and shows '{got[0].sidecar_error.split(': ', 1)[1]}'",
    )
