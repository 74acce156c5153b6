"""Only the software speaks: no tracked file tells the story of the project's own development.

Comments, docstrings, configuration headers and documents say what the code does and why,
never who wrote it, in which working period, for which ticket, on which branch or machine.
CHANGELOG.md is where history belongs, so it is not read; nor are binary files, nor this
module, whose samples are the phrases it forbids.
"""

from __future__ import annotations

import re
import subprocess
from collections.abc import Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SKIPPED = frozenset({"CHANGELOG.md", "tests/test_history_words.py"})

_MONTHS = "january|february|march|april|june|july|august|september|october|november|december"

# Each pattern (matched case-insensitively, line by line) with phrases it must catch.
PATTERNS: list[tuple[re.Pattern[str], tuple[str, ...]]] = [
    # a working period by number ("turn 12", "turns 13 and 14"); not a rover turning by an
    # angle or a distance ("turns 2 deg left", "a turn 10 m wide")
    (
        re.compile(
            r"\bturns? [0-9]+\b(?![.,][0-9])"
            r"(?!\s*(?:deg|degrees|rad|°|m\b|mm|cm|km|times|x\b|%|s\b|ms\b))",
            re.IGNORECASE,
        ),
        ("measured in turn 12", "turn 14's figures", "before turns 12 and 13"),
    ),
    # a working period by reference ("this turn's fixes", "last turn"); not a turn rate,
    # a turn's direction or the last turn of a path
    (
        re.compile(
            r"\b(?:this|last|previous|earlier) turn\b"
            r"(?![- ](?:rate|radius|direction|angle|limit|command|left|right|of\b))",
            re.IGNORECASE,
        ),
        ("this turn's fixes", "as measured last turn", "since the previous turn"),
    ),
    # a working period called a session ("session 3", "an earlier session", "that session's
    # runs"); a Zenoh session is neither numbered nor earlier, and "this session" is one
    (
        re.compile(
            r"\bsessions? [0-9]+\b|\b(?:earlier|previous|later|last|that) sessions?\b"
            r"|\bsession's machine\b",
            re.IGNORECASE,
        ),
        (
            "written in session 3",
            "an earlier session",
            "the previous session's run",
            "the soak, last session",
            "that session's other runs",
            "on this session's machine",
        ),
    ),
    # an issue by number ("issue 10", "issue 11's step budget", "issues 10 and 12")
    (
        re.compile(r"\bissues? #?[0-9]+\b", re.IGNORECASE),
        ("issue 10", "issue 11's step budget", "see issue #25"),
    ),
    # a ticket or pull request by hash ("#25", "PR #7", "fixes #3"); two digits alone, so a
    # colour ("#111", "#2563eb") or a format ("{x:#06x}") is not one
    (
        re.compile(
            r"(?<![\w&#])#[0-9]{2}\b"
            r"|\b(?:pr|pull request|ticket|bug|fix(?:es|ed)?|closes?)\s*#[0-9]+\b",
            re.IGNORECASE,
        ),
        ("the fix for #25", "PR #7", "fixes #3"),
    ),
    # who led the work ("the lead", "written by the lead"); not a lead-acid battery
    (
        re.compile(r"\bthe lead\b(?![- ](?:acid|screw|time|angle))", re.IGNORECASE),
        ("written by the lead", "the lead's scenarios"),
    ),
    # a helper as a person ("helper A", "a helper found"); not a helper function
    (
        re.compile(
            r"\bhelper [a-e]\b(?:'s)?"
            r"|\b(?:a|the|another|one) helper(?:'s)? (?:found|wrote|measured|said|reported|ran|"
            r"noticed|asked|suggested)\b",
            re.IGNORECASE,
        ),
        ("issue 10, helper A", "helper B's run", "a helper found it", "the helper measured"),
    ),
    # someone from outside as the finder ("a stranger's find", "a newcomer found");
    # not a variable of names that are not operators ("strangers = ...")
    (
        re.compile(
            r"\b(?:a|the) stranger\b|\bstranger's\b"
            r"|\bnewcomers? (?:found|noticed|reported|asked|tried|ran|hit)\b|\ba newcomer's\b",
            re.IGNORECASE,
        ),
        ("a stranger's find", "as the stranger saw", "a newcomer found", "a newcomer's report"),
    ),
    # authorship and review as history ("written by a helper", "the review found")
    (
        re.compile(
            r"\bwritten by (?:the lead|an? helper|helper|a stranger|a newcomer|me|us|the author|"
            r"an engineer|another engineer)\b"
            r"|\b(?:the|a) review(?:er)?(?:'s)? (?:found|case|asked|said|noted)\b",
            re.IGNORECASE,
        ),
        ("written by a helper", "the review found 0.002 rad", "the reviewer's case"),
    ),
    # scratch paths and scratch work ("/work/main", "/tmp/scratch", "a scratch measurement")
    (
        re.compile(
            r"/work/|/tmp/scratch|~/scratch"
            r"|\bscratch (?:measurement|run|copy|checkout|clone|machine|notes?|tree|branch)\b",
            re.IGNORECASE,
        ),
        ("cd /work/main", "in /tmp/scratch/run1", "(scratch measurement)"),
    ),
    # the machine the work was done on ("this machine", "the machine it was developed on",
    # "Firecracker"); a description ("a 2-vCPU AMD EPYC VM") is not history
    (
        re.compile(
            r"\bthis machine\b|\bthe machine it was (?:developed|written|built|measured|run) on\b"
            r"|\bfirecracker\b|\b(?:dev|development) (?:machine|box|vm|host)\b"
            r"|\bour (?:machine|vm|box|host)\b",
            re.IGNORECASE,
        ),
        (
            "certificates this machine does not have",
            "the machine it was developed on",
            "a Firecracker microVM",
            "on the development machine",
        ),
    ),
    # a date of work ("2026-12-16", "on 16 December", "December 16, 2026")
    (
        re.compile(
            rf"\b20[0-9]{{2}}-[01][0-9]-[0-3][0-9]\b"
            rf"|\b[0-3]?[0-9] (?:{_MONTHS}|may 20[0-9]{{2}})\b"
            rf"|\b(?:{_MONTHS}|may) [0-3]?[0-9](?:st|nd|rd|th)?,? 20[0-9]{{2}}\b",
            re.IGNORECASE,
        ),
        ("Measured 2026-12-16", "on 16 December", "December 16, 2026", "3 May 2026"),
    ),
    # a branch or a commit on one ("issue-11", "feature/hold", "on this branch",
    # "main at 3f687e7")
    (
        re.compile(
            r"\bissue-[0-9]+\b|\b(?:feature|bugfix|hotfix|wip|topic)/[\w.-]+"
            r"|\b(?:on|this|that|our|my) branch\b|\bbranch (?:main|master)\b"
            r"|\b(?:main|master|head) at [0-9a-f]{7,40}\b",
            re.IGNORECASE,
        ),
        (
            "the issue-11 branch",
            "merged from feature/hold-entry",
            "as on this branch",
            "main at 3f687e7",
        ),
    ),
]

# Sentences about the software that use the same words: none may match.
ORDINARY = (
    "the rover turns right",
    "positive steering turns right; a turn rate limit of 1 rad/s",
    "a command of 359 deg from 1 deg turns 2 deg left",
    "the last turn of the path",
    "the Zenoh session closes",
    "this session is laptop-2",
    "bound to this session's certificate or user name",
    "a helper function",
    "the helpers' priority and CPUs",
    "strangers = sorted(set(self.supervisors) - set(self.operators))",
    "one branch per layer",
    "background: #f3f4f6; color: #111;",
    'f"status {status.raw:#06x}"',
    "the issue is that the port closed",
    "a 2-vCPU AMD EPYC VM",
    "the file written by the recorder",
    "Copyright (c) 2026 The roverd authors",
    "scratch = tmp_path / 'tmp'",
)


def tracked_files(*pathspec: str) -> list[str]:
    """The repository's tracked files (``git ls-files``), optionally limited by a pathspec."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--", *pathspec],
        cwd=ROOT,
        capture_output=True,
        check=True,
    ).stdout.decode()
    return [name for name in listed.split("\0") if name]


def _text(path: Path) -> str | None:
    """A file's text, or None for a binary file (or one deleted in the working tree)."""
    try:
        data = path.read_bytes()
    except (FileNotFoundError, IsADirectoryError):
        return None
    if b"\0" in data:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def hits(names: Iterable[str]) -> list[str]:
    """``file:line:text`` of every line of ``names`` that a pattern matches."""
    found = []
    for name in names:
        if name in SKIPPED:
            continue
        text = _text(ROOT / name)
        if text is None:
            continue
        for number, line in enumerate(text.splitlines(), start=1):
            if any(pattern.search(line) for pattern, _ in PATTERNS):
                found.append(f"{name}:{number}:{line.strip()}")
    return found


def test_no_tracked_file_speaks_of_the_development() -> None:
    found = hits(tracked_files())
    assert not found, f"{len(found)} lines speak of the development:\n" + "\n".join(found)


def test_each_pattern_catches_what_it_is_for() -> None:
    missed = [
        f"{pattern.pattern!r} misses {sample!r}"
        for pattern, samples in PATTERNS
        for sample in samples
        if not pattern.search(sample)
    ]
    assert not missed, "\n".join(missed)


def test_ordinary_sentences_about_the_software_pass() -> None:
    caught = [
        f"{pattern.pattern!r} catches {sentence!r}"
        for sentence in ORDINARY
        for pattern, _ in PATTERNS
        if pattern.search(sentence)
    ]
    assert not caught, "\n".join(caught)
