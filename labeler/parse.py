"""Reading YES/NO out of real model output.

Models answer "Yes.", "**NO**", "Answer: YES", "<think>...</think> NO", or an answer followed
by reasoning. The parser is conservative: anything ambiguous (both words as answers, a
negated answer, a self-correction) is None, which the engine re-asks and finally records as
`unknown` — never silently NO. It never raises.
"""

from __future__ import annotations

import re
from typing import Literal

Verdict = Literal["yes", "no"]

_THINK = re.compile(r"<(think|thinking|reasoning)>.*?</\1>", re.S | re.I)
_MARKUP = re.compile(r"[*_`#>\"'“”‘’\[\]()]")
_WORD = re.compile(r"\b(yes|no)\b")
_MARKER = re.compile(
    r"\b(?:final answer|answer|verdict|response|output|label)\s*(?:is|was|would be|:|=|-|—)\s*"
    r"[^a-z]{0,3}(yes|no)\b"
)
_NEGATED = re.compile(
    r"\b(?:not|never|cannot|can't|cant|won't|wouldn't|isn't|no longer)\s+"
    r"(?:\w+\s+){0,2}(?:yes|no)\b"
)
_CORRECTION = re.compile(r"\b(?:wait|actually|correction|on second thought|i mean|rather|or)\b")
_BARE = {"yes": "yes", "no": "no", "y": "yes", "n": "no"}


def _normalize(text: str) -> str:
    text = _THINK.sub(" ", text)
    text = _MARKUP.sub(" ", text.lower())
    return re.sub(r"\s+", " ", text).strip()


def parse_answer(text: object) -> Verdict | None:
    """YES/NO from a model reply, or None when it cannot be read with confidence."""
    try:
        return _parse(text if isinstance(text, str) else "")
    except Exception:  # defensive: a parser bug must become "re-ask", never a crash
        return None


def _parse(raw: str) -> Verdict | None:
    if len(raw) > 20_000:
        raw = raw[:20_000]
    t = _normalize(raw)
    if not t:
        return None
    bare = t.strip(" .!?,;:-")
    if bare in _BARE:
        return _BARE[bare]  # type: ignore[return-value]
    if "yes or no" in t or "yes/no" in t or "no or yes" in t:
        t = t.replace("yes or no", " ").replace("yes/no", " ").replace("no or yes", " ")
    markers = {m.group(1) for m in _MARKER.finditer(t)}
    if len(markers) == 1:
        return markers.pop()  # type: ignore[return-value]
    if len(markers) > 1:
        return None
    words = [m.group(1) for m in _WORD.finditer(t)]
    if not words:
        return None
    lead = re.match(r"^[^a-z0-9]*(yes|no)\b(.?)", t)
    if lead:
        answer, boundary = lead.group(1), lead.group(2)
        rest = t[lead.end() :]
        opposite = "no" if answer == "yes" else "yes"
        if boundary in (".", "!", ""):
            # An answer ending its sentence; what follows is explanation unless it
            # corrects itself towards the other answer.
            if re.search(_CORRECTION.pattern + r".{0,20}\b" + opposite + r"\b", rest):
                return None
            if re.match(r"^\s*(and|or|but)\b", rest):
                return None
            return answer  # type: ignore[return-value]
        if opposite in words[1:] or _CORRECTION.search(rest[:40]):
            return None
        return answer  # type: ignore[return-value]
    if len(set(words)) == 1 and len(words) == 1 and not _NEGATED.search(t):
        return words[0]  # type: ignore[return-value]
    return None
