"""Cost you can see and set: image tokens, prices, the dry-run table and the run summary,
through the CLI against a fake OpenAI-compatible server on 127.0.0.1."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from labeler.cli import main
from labeler.vlm.pricing import Price, RunCost, Usage, estimate, image_tokens, price_for
from tests.support.vlm_servers import FakeOpenAIServer


def test_image_tokens_follow_each_providers_rules() -> None:
    g3 = "gemini-3-flash-preview"
    assert [image_tokens("gemini", g3, r) for r in ("low", "medium", "high", None)] == [
        280,
        560,
        1120,
        1120,
    ]
    assert image_tokens("gemini", "gemini-2.5-flash", None, (320, 240)) == 258
    assert image_tokens("gemini", "gemini-2.5-flash", None, (1920, 1080)) == 258 * 3 * 2
    assert image_tokens("gemini", "gemini-2.5-flash", "low") == 64
    assert image_tokens("openai", "gpt-4o", "low") == 85
    assert image_tokens("openai", "gpt-4o", None, (640, 480)) == 85 + 170 * 2
    assert image_tokens("openai", "gpt-4o", None, (4096, 2048)) == 85 + 170 * 3 * 2
    assert image_tokens("stub", "", None) == 0


def test_prices_come_from_the_table_or_the_flags() -> None:
    assert price_for("gemini-2.5-flash-lite-001") == Price(0.10, 0.40)  # longest prefix
    assert price_for("gemini-2.5-flash") == Price(0.30, 2.50)
    assert price_for("gemini-3-flash-preview", 1.0) == Price(1.0, 3.00)
    assert price_for("qwen2.5-vl") is None
    assert price_for("qwen2.5-vl", 0.0, 0.0) == Price(0.0, 0.0)
    u = Usage(10, 1_000_000, 500_000)
    assert u.cost(Price(2.0, 12.0)) == pytest.approx(8.0)
    assert u.cost(Price(2.0, 12.0), batch=True) == pytest.approx(4.0)


def test_a_thousand_one_minute_episodes_at_low_resolution_on_flash_batch() -> None:
    # 1,000 one-minute episodes at 1 Hz with current + previous frame: 60k queries, 120k images.
    u = estimate("gemini", "gemini-3-flash-preview", "low", "none", 60_000, 120_000, 100)
    assert u.tokens_in == 120_000 * 280 + 60_000 * 100
    flash_low = u.cost(Price(0.50, 3.00), batch=True)
    pro = estimate("gemini", "gemini-3-pro-preview", None, None, 60_000, 120_000, 100)
    assert 9 < flash_low < 12 and pro.cost(Price(2.0, 12.0), batch=True) > 140
    table = RunCost("gemini", "gemini-3-flash-preview", "low", "none", "p" * 400).dry_run(
        60_000, 120_000
    )
    assert "gemini (this run)" in table and "gpt-4o" in table


def _args(srv: FakeOpenAIServer, cache: Path, *extra: str) -> list[str]:
    return [
        "--task",
        "drawer_search",
        "--vlm",
        "openai",
        "--model",
        "fake-vl",
        "--base-url",
        srv.url,
        "--cache",
        str(cache),
        "-q",
        *extra,
    ]


def test_dry_run_shows_tokens_and_cost_per_backend(make_episode, tmp_path, capsys) -> None:
    ep = make_episode("ep", "mcap")
    with FakeOpenAIServer() as srv:
        assert main([str(ep), *_args(srv, tmp_path / "c.sqlite", "--dry-run")]) == 0
        out = capsys.readouterr().out
        row = next(line for line in out.splitlines() if "(this run)" in line)
        assert "fake-vl" in row and row.split()[-2:] == ["?", "?"]  # no price for fake-vl
        assert "no price known for 'fake-vl': pass --price-in and --price-out" in out
        args = _args(
            srv, tmp_path / "c.sqlite", "--dry-run", "--price-in", "1000", "--price-out", "0"
        )
        assert main([str(ep), *args, "--media-resolution", "low"]) == 0
        out = capsys.readouterr().out
        assert "no price known" not in out
        row = next(line for line in out.splitlines() if "(this run)" in line).split()
        assert row[:6] == ["openai", "(this", "run)", "fake-vl", "low", "default"]
        tokens_in = int(row[6].replace(",", ""))
        assert tokens_in > 7 * 85  # 7 queries, at least one low-detail image each
        assert row[8] == f"${tokens_in * 1000 / 1e6:,.2f}"
        assert srv.request_count == 0  # a dry run sends nothing


def test_summary_reports_the_billed_tokens_and_their_cost(make_episode, tmp_path, capsys) -> None:
    ep = make_episode("ep", "mcap")
    with FakeOpenAIServer() as srv:
        args = _args(srv, tmp_path / "c.sqlite", "--price-in", "2", "--price-out", "10")
        assert main([str(ep), *args]) == 0
        sent_in = sum(r.tokens_in for r in srv.requests)
        sent_out = sum(r.tokens_out for r in srv.requests)
        out = capsys.readouterr().out
        line = next(x for x in out.splitlines() if x.startswith("cost of"))
        assert line.startswith(f"cost of 7 requests: {sent_in:,} input + {sent_out:,} output")
        usd = (sent_in * 2 + sent_out * 10) / 1e6
        assert re.search(r"\$[0-9.]+", line).group() == f"${usd:.4f}"  # type: ignore[union-attr]
        # Another media resolution is another cache key: asked again, not served cached.
        assert main([str(ep), *args, "--force", "--media-resolution", "low"]) == 0
        assert srv.request_count == 14
        assert main([str(ep), *args, "--force", "--media-resolution", "low"]) == 0
        assert srv.request_count == 14  # same settings: all from the cache
        assert "cost of 0 requests" in capsys.readouterr().out


def test_cost_flags_are_checked_up_front(make_episode, tmp_path, capsys) -> None:
    ep = make_episode("ep", "mcap")
    with FakeOpenAIServer() as srv:
        args = _args(srv, tmp_path / "c.sqlite")
        assert main([str(ep), *args, "--price-in", "-1"]) == 2
        assert "--price-in -1.0: must be a non-negative price" in capsys.readouterr().err
        assert main([str(ep), *args, "--batch", "--reasoning-effort", "low"]) == 2
        assert "not applied to --batch jobs" in capsys.readouterr().err
        with pytest.raises(SystemExit):
            main([str(ep), *args, "--media-resolution", "ultra"])
        assert srv.request_count == 0


def test_score_compare_puts_quality_and_cost_side_by_side(make_episode, tmp_path, capsys) -> None:
    from labeler.score_cli import main as score_main

    d = tmp_path / "eps"
    d.mkdir()
    make_episode("a", "mcap", folder=d, events=((1.5, 3.0),))
    make_episode("b", "mcap", folder=d, events=((2.5, 4.0),))
    cache = tmp_path / "c.sqlite"
    with FakeOpenAIServer() as srv:
        remote = (
            f"label=mini-low,vlm=openai,model=gpt-4o-mini,base_url={srv.url},media_resolution=low"
        )
        args = [str(d), "--task", "drawer_search", "--against", "ground-truth", "--cache",
                str(cache), "--compare", "stub", "--compare", remote]  # fmt: skip
        assert score_main([*args, "--json", str(tmp_path / "s.json")]) in (0, 1)
        sent_in = sum(r.tokens_in for r in srv.requests)
        sent_out = sum(r.tokens_out for r in srv.requests)
        n_sent = srv.request_count
        out = capsys.readouterr().out
        header, _, stub_row, mini_row = out.splitlines()[:4]
        assert header.split()[-2:] == ["est_cost", "billed"]
        assert stub_row.split()[0] == "stub" and stub_row.split()[-2:] == ["$0", "$0"]
        est, billed = mini_row.split()[-2:]
        assert mini_row.split()[0] == "mini-low"
        assert billed == f"${(sent_in * 0.15 + sent_out * 0.60) / 1e6:.4f}"
        cost = json.loads((tmp_path / "s.json").read_text())["variants"][1]["cost"]
        assert cost["requests"] == n_sent > 0 and cost["tokens_in"] == sent_in
        assert cost["est_usd"] == est
        assert score_main(args) in (0, 1)  # again: every answer from the cache
        assert srv.request_count == n_sent
        again = capsys.readouterr().out.splitlines()[3].split()
        assert again[-2:] == [est, "$0"]  # same estimate, nothing billed
