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


def _s(text: str) -> str:
    """A sample phrase, written with a ``|`` inside its key word (``"tu|rn 12"``) so that this
    file's own text is not a hit for a plain ``grep`` of the same words (as the repository's
    hooks run), and joined here."""
    return text.replace("|", "")


_MONTHS = "january|february|march|april|june|july|august|september|october|november|december"

# Each pattern (matched case-insensitively, line by line) with phrases it must catch.
PATTERNS: list[tuple[re.Pattern[str], tuple[str, ...]]] = [
    # a working period by number (the word and a number); not a rover turning by an angle
    # or a distance
    (
        re.compile(
            r"\bturns? [0-9]+\b(?![.,][0-9])"
            r"(?!\s*(?:deg|degrees|rad|°|m\b|mm|cm|km|times|x\b|%|s\b|ms\b))",
            re.IGNORECASE,
        ),
        (_s("measured in tu|rn 12"), _s("tu|rn 14's figures"), _s("before tu|rns 12 and 13")),
    ),
    # a working period by reference (this, last, previous or earlier one); not a turn rate,
    # a turn's direction or the final turn of a path
    (
        re.compile(
            r"\b(?:this|last|previous|earlier) turn\b"
            r"(?![- ](?:rate|radius|direction|angle|limit|command|left|right|of\b))",
            re.IGNORECASE,
        ),
        (_s("this tu|rn's fixes"), _s("as measured last tu|rn"), _s("since the previous tu|rn")),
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
            _s("written in session 3"),
            _s("an earlier session"),
            _s("the previous session's run"),
            _s("the soak, last session"),
            _s("that session's other runs"),
            _s("on this session's machine"),
        ),
    ),
    # an issue by number
    (
        re.compile(r"\bissues? #?[0-9]+\b", re.IGNORECASE),
        (_s("is|sue 10"), _s("is|sue 11's step budget"), _s("see is|sue #25")),
    ),
    # a ticket or pull request by hash ("#25", "PR #7", "fixes #3"); two digits alone, so a
    # colour ("#111", "#2563eb") or a format ("{x:#06x}") is not one
    (
        re.compile(
            r"(?<![\w&#])#[0-9]{2}\b"
            r"|\b(?:pr|pull request|ticket|bug|fix(?:es|ed)?|closes?)\s*#[0-9]+\b",
            re.IGNORECASE,
        ),
        (_s("the fix for #25"), _s("PR #7"), _s("fixes #3")),
    ),
    # who led the work; not a lead-acid battery
    (
        re.compile(r"\bt[h]e lead\b(?![- ](?:acid|screw|time|angle))", re.IGNORECASE),
        (_s("written by the le|ad"), _s("the le|ad's scenarios")),
    ),
    # a helper as a person (by letter, or one that found or wrote); not a helper function
    (
        re.compile(
            r"\bhelper [a-e]\b(?:'s)?"
            r"|\b(?:a|the|another|one) helper(?:'s)? (?:found|wrote|measured|said|reported|ran|"
            r"noticed|asked|suggested)\b",
            re.IGNORECASE,
        ),
        (
            _s("is|sue 10, he|lper A"),
            _s("he|lper B's run"),
            _s("a he|lper found it"),
            _s("the he|lper measured"),
        ),
    ),
    # someone from outside as the finder;
    # not a variable of names that are not operators ("strangers = ...")
    (
        re.compile(
            r"\b(?:a|the) stranger\b|\bstranger's\b"
            r"|\bnewcomers? (?:found|noticed|reported|asked|tried|ran|hit)\b|\ba newcomer's\b",
            re.IGNORECASE,
        ),
        (
            _s("a st|ranger's find"),
            _s("as the st|ranger saw"),
            _s("a newcomer found"),
            _s("a newcomer's report"),
        ),
    ),
    # authorship and review as history ("written by a helper", "the review found")
    (
        re.compile(
            r"\bwritten by (?:t[h]e lead|an? helper|helper|a strange[r]|a newcomer|me|us|"
            r"the author|"
            r"an engineer|another engineer)\b"
            r"|\b(?:the|a) review(?:er)?(?:'s)? (?:found|case|asked|said|noted)\b",
            re.IGNORECASE,
        ),
        (_s("written by a he|lper"), _s("the review found 0.002 rad"), _s("the reviewer's case")),
    ),
    # scratch paths and scratch work
    (
        re.compile(
            r"/wor[k]/|/tmp/scratch|~/scratch"
            r"|\bscratch (?:measurement|run|copy|checkout|clone|machine|notes?|tree|branch)\b",
            re.IGNORECASE,
        ),
        (_s("cd /wo|rk/main"), _s("in /tmp/scratch/run1"), _s("(scratch measurement)")),
    ),
    # the machine the work was done on (named as such, or by its hypervisor); a description
    # ("a 2-vCPU AMD EPYC VM") is not history
    (
        re.compile(
            r"\bthis mac[h]ine\b"
            r"|\bthe mac[h]ine it was (?:developed|written|built|measured|run) on\b"
            r"|\bfirecracke[r]\b|\b(?:dev|development) (?:machine|box|vm|host)\b"
            r"|\bour (?:machine|vm|box|host)\b",
            re.IGNORECASE,
        ),
        (
            _s("certificates this mac|hine does not have"),
            _s("the mac|hine it was developed on"),
            _s("a Fir|ecracker microVM"),
            _s("on the development machine"),
        ),
    ),
    # a date of work (ISO, or a day and a month)
    (
        re.compile(
            rf"\b20[0-9]{{2}}-[01][0-9]-[0-3][0-9]\b"
            rf"|\b[0-3]?[0-9] (?:{_MONTHS}|may 20[0-9]{{2}})\b"
            rf"|\b(?:{_MONTHS}|may) [0-3]?[0-9](?:st|nd|rd|th)?,? 20[0-9]{{2}}\b",
            re.IGNORECASE,
        ),
        (
            _s("Measured 2026-12|-16"),
            _s("on 16 Dec|ember"),
            _s("December 16, 20|26"),
            _s("3 May 20|26"),
        ),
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
            _s("the is|sue-11 branch"),
            _s("merged from feature/hold-entry"),
            _s("as on this branch"),
            _s("main at 3f687e7"),
        ),
    ),
]

# Sentences about the software that use the same words: none may match.
ORDINARY = (
    _s("the rover tu|rns right"),
    _s("positive steering tu|rns right; a tu|rn rate limit of 1 rad/s"),
    _s("a command of 359 deg from 1 deg tu|rns 2 deg left"),
    _s("the last tu|rn of the path"),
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
