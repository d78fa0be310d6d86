"""Fault-suite fixtures: a private copy of the session's synthetic dataroot per test, and one small
built dataset folder per session (copied before any test damages it)."""

from __future__ import annotations

import shutil

import pytest

from tests.faults.util import SOME_FRAMES, cli, stage2_split


@pytest.fixture
def source(synth_root, tmp_path):
    """A copy of the session dataroot under tmp_path/src: (dataroot Path, version)."""
    dataroot, version = synth_root
    copy = tmp_path / "src"
    shutil.copytree(dataroot, copy)
    return copy, version


@pytest.fixture(scope="session")
def fault_dataset(synth_root, tmp_path_factory):
    """A dataset folder built from SOME_FRAMES keyframes of the session dataroot (never damaged)."""
    from moral_bench.builders.build import build_dataset

    dataroot, version = synth_root
    out = tmp_path_factory.mktemp("faults") / "ds"
    build_dataset(dataroot, version, out, frames=SOME_FRAMES, seed=1, progress=False)
    return out


@pytest.fixture
def dataset(fault_dataset, tmp_path):
    """A private copy of the session's built dataset folder under tmp_path/ds."""
    copy = tmp_path / "ds"
    shutil.copytree(fault_dataset, copy)
    return copy


@pytest.fixture
def oracle(dataset, capsys):
    """(split, predictions path) of the oracle baseline on the private dataset copy's stage-2 split."""
    split = stage2_split(dataset)
    preds = dataset.parent / "preds.jsonl"
    args = ("predict", "--baseline", "oracle", "--dataset", dataset, "--config", "stage2", "--split", split)
    assert cli(capsys, *args, "--out", preds)[0] == 0
    return split, preds
