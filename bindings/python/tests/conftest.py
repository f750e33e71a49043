"""Shared fixtures: the repository's lines and policy, and short lines."""

import os
import pathlib
import re

import pytest

import fmsched

REPO = pathlib.Path(__file__).resolve().parents[3]
CASE_STUDY = REPO / "examples" / "lines" / "paper-case-study.yaml"
POLICY = REPO / "examples" / "policies" / "paper-case-study.safetensors"


def with_horizon(hours: float, extra: str = "") -> str:
    """The case study's YAML with another shift length (and extra keys)."""
    text = CASE_STUDY.read_text()
    text, n = re.subn(r"^horizon_h: *8\b", f"horizon_h: {hours}", text, flags=re.M)
    assert n == 1, "the case study's horizon line moved"
    return text + extra


@pytest.fixture(scope="session")
def case_study() -> fmsched.Line:
    return fmsched.Line.from_file(CASE_STUDY)


@pytest.fixture(scope="session")
def short_line() -> fmsched.Line:
    """The case study over a quarter of an hour: an episode of ~50 decisions."""
    return fmsched.Line.from_yaml(with_horizon(0.25), "short-line")


@pytest.fixture(scope="session")
def policy_path() -> pathlib.Path:
    return POLICY


def cli_binary():
    """The `fmsched` binary: $FMSCHED_BIN, else the workspace's debug or
    release build. None if there is none (CI builds it with `cargo test`)."""
    env = os.environ.get("FMSCHED_BIN")
    if env:
        return pathlib.Path(env)
    for profile in ("debug", "release"):
        p = REPO / "target" / profile / "fmsched"
        if p.is_file():
            return p
    return None
