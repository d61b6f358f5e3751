"""Replay every kept fuzz input (seeds and the inputs of crashes found and fixed) through its target: each must be
accepted or refused with the project's domain error. Fast, and Atheris is not needed (``bench/atheris_fuzz.py``
runs the long coverage-guided search)."""

from __future__ import annotations

import traceback
from pathlib import Path

import pytest
from fuzz.targets import CORPUS, MAX_LEN, TARGETS

FILES = sorted(p for p in CORPUS.glob("*/*") if p.is_file())


def test_every_target_has_a_corpus_and_every_corpus_a_target() -> None:
    folders = {p.name for p in CORPUS.iterdir() if p.is_dir() and not p.name.startswith("__")}
    assert folders == set(TARGETS), f"corpus folders {sorted(folders)} against targets {sorted(TARGETS)}"
    assert set(MAX_LEN) == set(TARGETS)
    for name in TARGETS:
        seeds = list((CORPUS / name).glob("seed-*"))
        assert seeds, f"target {name} has no seed in {CORPUS / name}"
        assert all(p.stat().st_size <= MAX_LEN[name] for p in seeds), f"{name}: a seed is longer than its max_len"


def test_the_corpus_stays_small() -> None:
    assert sum(p.stat().st_size for p in FILES) < 512 * 1024


@pytest.mark.parametrize("path", FILES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_corpus_input_is_accepted_or_refused(path: Path) -> None:
    target = path.parent.name
    try:
        TARGETS[target](path.read_bytes())
    except Exception as exc:  # everything but the domain refusal (which the target catches) is a crash
        where = "".join(traceback.format_exception(exc)[-6:])
        pytest.fail(f"target {target}, input {path.name}: {type(exc).__name__}: {exc}\n{where}")
