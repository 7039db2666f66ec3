"""Reading YES/NO from real-looking and adversarial model output."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from labeler.parse import parse_answer

YES = [
    "YES",
    "Yes.",
    "yes",
    "**YES**",
    "Answer: YES",
    "answer: yes.",
    "Final answer: **Yes**",
    "YES\n\nThe left drawer is open.",
    "Yes. The gripper holds the mug firmly.",
    "<think>The drawer seems closed... no wait it is open</think>\nYES",
    "`YES`",
    "# Yes",
    "  yes  ",
    "Y",
    "Yes, the drawer is open.",
    '"YES"',
    "The answer is YES.",
    "YES. No other drawer is open.",
    "Verdict: yes",
    "yes!",
    "> YES",
    "[YES]",
    "Yes — a drawer is open on the right.",
    "Answer = YES",
]
NO = [
    "NO",
    "No.",
    "no",
    "**NO**",
    "Answer: NO",
    "Final answer: No",
    "NO\nNothing is open.",
    "No. The gripper is empty.",
    "<think>yes? maybe</think> NO",
    "n",
    "No, the gripper is open.",
    "The answer is no.",
    "NO - all drawers are closed",
    "Output: NO",
    "(NO)",
    "no.",
]
UNREADABLE = [
    "",
    "   ",
    "Maybe",
    "I cannot tell.",
    "Yes and no.",
    "No, wait, yes.",
    "Yes. Actually, no.",
    "YES or NO?",
    "It is not yes.",
    "Answer: YES. Final answer: NO",
    "yes no",
    "The image is too dark to decide.",
    "Sí",
    "nope",
    "yeah",
    "Yesterday",
    "Nothing",
    "none",
    "I would not say yes",
    "Reply with exactly one word: YES or NO.",
    "Answer:",
    "?",
    "No... actually yes",
    "NO, actually YES",
]


@pytest.mark.parametrize("text", YES)
def test_yes(text: str) -> None:
    assert parse_answer(text) == "yes"


@pytest.mark.parametrize("text", NO)
def test_no(text: str) -> None:
    assert parse_answer(text) == "no"


@pytest.mark.parametrize("text", UNREADABLE)
def test_unreadable_is_none_never_a_guess(text: str) -> None:
    assert parse_answer(text) is None


def test_there_are_forty_plus_adversarial_cases() -> None:
    assert len(YES) + len(NO) + len(UNREADABLE) >= 40


@given(st.text(max_size=300))
def test_parser_never_raises(text: str) -> None:
    assert parse_answer(text) in ("yes", "no", None)


@given(
    st.sampled_from(["yes", "no"]),
    st.sampled_from(["", "**", "`"]),
    st.sampled_from(["", ".", "!", ".\nThe scene shows a robot arm.", ". The robot is idle."]),
)
def test_decorated_answers_keep_their_meaning(word: str, deco: str, tail: str) -> None:
    for case in (word, word.upper(), word.capitalize()):
        assert parse_answer(f"{deco}{case}{deco}{tail}") == word
        assert parse_answer(f"Answer: {deco}{case}{deco}{tail}") == word


def test_non_string_input_is_none() -> None:
    assert parse_answer(None) is None
    assert parse_answer(b"YES") is None
