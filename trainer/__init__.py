"""Training BPP and its baselines (`bpp-train`) and the inference API.

`import trainer` stays cheap: torch loads only when `trainer.load_policy` is first used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from trainer.policy import LoadedPolicy, PolicyConfig, load_policy

__all__ = ["LoadedPolicy", "PolicyConfig", "load_policy"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from trainer import policy

        return getattr(policy, name)
    raise AttributeError(f"module 'trainer' has no attribute {name!r}")
