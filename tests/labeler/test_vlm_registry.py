"""The backend registry: what differs by backend follows its declared `Capabilities`, never
its name, so a new backend is its module plus one registry entry."""

from __future__ import annotations

import pytest

from labeler.batch.providers import PROVIDERS, make_provider
from labeler.errors import BatchApiError
from labeler.flags import LabelFlags
from labeler.guards import check_flags
from labeler.vlm import BACKENDS, Registered, capabilities, configured, make_backend
from labeler.vlm.base import BackendConfig, Capabilities, VlmBackend, is_loopback
from labeler.vlm.pricing import RunCost, Usage, bills_tokens, estimate, image_tokens
from labeler.vlm.stub import StubBackend
from trainer.core.history import default_latency


class ToyBackend(StubBackend):
    """A throwaway backend: the stub's answers under another name."""

    name = "toy"


def _toy(cfg: BackendConfig) -> VlmBackend:
    return ToyBackend(cfg)


def _register(monkeypatch: pytest.MonkeyPatch, name: str, caps: Capabilities) -> None:
    monkeypatch.setitem(BACKENDS, name, Registered(_toy, caps))


def test_a_registered_backend_is_built_and_keyed_as_it_declares(monkeypatch) -> None:
    _register(monkeypatch, "toy", Capabilities(key_env=("TOY_KEY", "TOY_OTHER_KEY")))
    monkeypatch.delenv("TOY_KEY", raising=False)
    monkeypatch.setenv("TOY_OTHER_KEY", "secret")
    cfg = configured("toy", BackendConfig())
    assert cfg.api_key == "secret"
    assert isinstance(make_backend("toy", cfg), ToyBackend)


def test_guards_pricing_and_latency_follow_a_new_backends_capabilities(monkeypatch) -> None:
    def tokens(model: str, media: str | None, size: tuple[int, int]) -> int:
        return 7 if media == "low" else 70

    here = "http://127.0.0.1:8000/v1"
    _register(
        monkeypatch,
        "toy",
        Capabilities(location="server", batch="openai", image_tokens=tokens),
    )
    assert check_flags(LabelFlags(vlm="toy", batch=True)) is None
    assert bills_tokens("toy") and image_tokens("toy", "m", "low") == 7
    assert estimate("toy", "m", None, "none", 2, 4, 10).tokens_in == 4 * 70 + 2 * 10
    assert (
        RunCost("toy", "m", None, None, "p")
        .reported(Usage(1, 10, 1))
        .startswith("cost of 1 requests: 10 input + 1 output tokens; no price known for model 'm'")
    )
    assert default_latency([("toy", None)]) == 3.0
    assert default_latency([("toy", here)]) == 0.0

    _register(monkeypatch, "toy", Capabilities(location="local"))
    assert check_flags(LabelFlags(vlm="toy", batch=True)) == (
        "--batch needs --vlm gemini or --vlm openai"
    )
    assert not bills_tokens("toy") and image_tokens("toy", "m", None) == 0
    assert RunCost("toy", "m", None, None, "p").reported(Usage(1, 10, 1)) == (
        "cost: none (toy answers locally)"
    )
    assert default_latency([("toy", None)]) == 0.0


def test_a_built_in_name_does_whatever_its_entry_declares(monkeypatch) -> None:
    # Swap gemini's capabilities for a local backend's: every check follows the record.
    _register(monkeypatch, "gemini", Capabilities(location="local"))
    assert check_flags(LabelFlags(vlm="gemini", batch=True)) == "--batch needs --vlm openai"
    assert not bills_tokens("gemini") and image_tokens("gemini", "gemini-2.5-flash", None) == 0
    assert default_latency([("gemini", None)]) == 0.0


def test_a_backend_without_a_batch_provider_is_refused_naming_the_fix(monkeypatch) -> None:
    _register(monkeypatch, "toy", Capabilities())
    backend = make_backend("toy", BackendConfig())
    with pytest.raises(BatchApiError, match="backend 'toy' has no batch API; use --vlm gemini"):
        make_provider(backend, BackendConfig())


def test_every_built_in_batch_provider_exists_and_unknown_names_get_the_defaults() -> None:
    for name, entry in BACKENDS.items():
        assert entry.capabilities.batch is None or entry.capabilities.batch in PROVIDERS, name
    assert capabilities("no_such_backend") == Capabilities()
    assert not Capabilities().answers_locally("http://127.0.0.1:8000")  # remote stays remote


def test_the_distilled_detector_declares_itself_local_through_its_entry_point() -> None:
    caps = capabilities("distilled")
    assert caps.answers_locally() and caps.batch is None and caps.image_tokens is None


@pytest.mark.parametrize(
    ("url", "here"),
    [
        ("http://127.0.0.1:8000/v1", True),
        ("http://127.3.2.1/v1", True),
        ("http://[::1]:8000/v1", True),
        ("http://localhost:11434/v1", True),
        ("HTTP://LocalHost/v1", True),
        ("127.0.0.1:8000", True),
        ("http://10.0.0.7:8000/v1", False),
        ("https://api.openai.com/v1", False),
        ("http://localhost.example.com/v1", False),
        ("http://[::1", False),
        ("", False),
        (None, False),
    ],
)
def test_loopback_urls_are_this_machine(url: str | None, here: bool) -> None:
    assert is_loopback(url) is here
    assert Capabilities(location="server").answers_locally(url) is here


def test_the_distilled_detectors_old_name_still_resolves_but_is_not_listed() -> None:
    from labeler.vlm import backend_names, canonical

    assert canonical("detector") == "distilled" and canonical("openai") == "openai"
    assert capabilities("detector") == capabilities("distilled")
    assert capabilities("distilled").location == "local"
    assert "distilled" in backend_names() and "detector" not in backend_names()
