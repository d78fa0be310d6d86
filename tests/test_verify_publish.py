"""verify (re-hash against the manifest) and publish (operations, tag, refusal) on hand-made folders.

The end-to-end build test (tests/test_build.py) runs both on a real built folder too.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from moral_bench.builders import publish, verify
from moral_bench.cli import main
from moral_bench.errors import BadInput, DatasetError

FILES = {
    "README.md": b"---\nconfigs: []\n---\n# card\n",
    "rejection_report.json": b"{}\n",
    "stage1/train-00000-of-00001.parquet": b"PAR1-fake-train",
    "stage1/test-00000-of-00001.parquet": b"PAR1-fake-test",
}


def _folder(root: Path, version: str = "1.2.3") -> Path:
    for name, data in FILES.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_bytes(data)
    manifest = {"dataset_version": version, "files": verify.file_entries(root)}
    (root / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return root


def test_file_entries_hash_every_file_but_the_manifest(tmp_path):
    root = _folder(tmp_path)
    entries = json.loads((root / "manifest.json").read_text())["files"]
    assert list(entries) == sorted(FILES)
    for name, data in FILES.items():
        assert entries[name] == {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


def test_verify_ok_and_cli_exit_0(tmp_path, capsys):
    root = _folder(tmp_path)
    report = verify.verify_folder(root)
    assert report.ok and report.checked == 4
    # hub bookkeeping is not dataset content
    (root / ".gitattributes").write_text("*.parquet filter=lfs\n")
    (root / ".cache" / "huggingface").mkdir(parents=True)
    (root / ".cache" / "huggingface" / "x.lock").write_text("")
    assert main(["verify", str(root)]) == 0
    assert f"ok: 4 files match {root / 'manifest.json'} (dataset 1.2.3)" in capsys.readouterr().out


def test_verify_reports_changed_missing_and_extra(tmp_path, capsys):
    root = _folder(tmp_path)
    shard = root / "stage1/train-00000-of-00001.parquet"
    data = bytearray(shard.read_bytes())
    data[5] ^= 0x01  # one flipped bit, same size
    shard.write_bytes(bytes(data))
    (root / "stage1/test-00000-of-00001.parquet").unlink()
    (root / "stage2").mkdir()
    (root / "stage2/train-00000-of-00001.parquet").write_bytes(b"x")
    (root / "loader.py").write_text("print('no scripts')\n")
    (root / "README.md").write_bytes(FILES["README.md"] + b"more\n")  # a size change
    report = verify.verify_folder(root)
    assert not report.ok
    assert report.changed == ["README.md", "stage1/train-00000-of-00001.parquet"]
    assert report.missing == ["stage1/test-00000-of-00001.parquet"]
    assert report.extra == ["loader.py", "stage2/train-00000-of-00001.parquet"]
    assert main(["verify", str(root)]) == 2
    err = capsys.readouterr().err
    assert "changed: stage1/train-00000-of-00001.parquet" in err
    assert "missing: stage1/test-00000-of-00001.parquet" in err
    assert "extra:   loader.py" in err and "Traceback" not in err


def test_a_hand_made_manifest_says_its_consistency_was_not_checked(tmp_path, capsys):
    root = _folder(tmp_path)  # no "schema": not written by moral-bench build
    report = verify.verify_folder(root)
    assert report.ok and report.inconsistent is None
    assert report.describe().endswith(
        '(dataset 1.2.3); manifest consistency not checked (no "schema": not written by moral-bench build)'
    )


def test_a_build_manifest_is_checked_against_itself(tmp_path, capsys):
    root = _folder(tmp_path)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["schema"] = "moral-bench/manifest/v1"  # claims to be a build's, holds none of its fields
    (root / "manifest.json").write_text(json.dumps(manifest))
    report = verify.verify_folder(root)
    assert not report.ok
    assert report.inconsistent == [
        "\"dataset_version\" '1.2.3' is not the version the dataset card (README.md) states",
        '"package_version" must be a non-empty string, got None',
        '"spec_version" must be a non-empty string, got None',
        '"renderer_version" must be a non-empty string, got None',
        '"schema_version" must be a non-empty string, got None',
        '"rubric_version" must be a non-empty string, got None',
        '"splits" must map train, validation, test to sample tokens',
    ]
    assert main(["verify", str(root)]) == 2
    assert '  manifest.json: "splits" must map train, validation, test' in capsys.readouterr().err


def test_verify_without_manifest_is_bad_input(tmp_path, capsys):
    assert main(["verify", str(tmp_path)]) == 2
    assert "no manifest.json" in capsys.readouterr().err
    (tmp_path / "manifest.json").write_text('{"files": 3}')
    with pytest.raises(DatasetError, match='"files" must map each path'):
        verify.verify_folder(tmp_path)


def test_operations_are_the_exact_publish_plan():
    manifest = {
        "dataset_version": "2.0.1",
        "files": {
            "stage1/train-00000-of-00001.parquet": {"sha256": "b" * 64, "bytes": 20},
            "README.md": {"sha256": "a" * 64, "bytes": 10},
        },
    }
    raw = b'{"x": 1}\n'
    ops = publish.operations(manifest, raw, "org/moral-bench", private=True)
    assert [op.describe() for op in ops] == [
        "create_repo  org/moral-bench (dataset, private, exist_ok)",
        f"upload       README.md (10 bytes, sha256 {'a' * 64})",
        f"upload       stage1/train-00000-of-00001.parquet (20 bytes, sha256 {'b' * 64})",
        f"upload       manifest.json (9 bytes, sha256 {hashlib.sha256(raw).hexdigest()})",
        "create_tag   v2.0.1 on the upload commit of org/moral-bench",
    ]
    assert publish.operations(manifest, raw, "org/x", tag="v2.0.1-rc.1")[-1].tag == "v2.0.1-rc.1"
    with pytest.raises(BadInput, match="--tag must be v followed by a semantic version"):
        publish.operations(manifest, raw, "org/x", tag="2.0.1")
    for bad in ("moral-bench", "org/", "a/b/c", "org/../x"):
        with pytest.raises(BadInput, match="--repo must be ORG/NAME"):
            publish.operations(manifest, raw, bad)


def test_publish_dry_run_cli_prints_every_file_and_the_tag(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("HF_TOKEN", raising=False)
    root = _folder(tmp_path)
    assert main(["publish", str(root), "--repo", "org/moral-bench", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "dry run: 7 operations for org/moral-bench (nothing sent)" in out
    for name, data in FILES.items():
        assert f"upload       {name} ({len(data)} bytes, sha256 {hashlib.sha256(data).hexdigest()})" in out
    assert "create_tag   v1.2.3" in out and "(dataset, public, exist_ok)" in out


def test_publish_refuses_a_folder_that_fails_verify(tmp_path, capsys):
    root = _folder(tmp_path)
    (root / "README.md").write_text("edited\n")
    assert main(["publish", str(root), "--repo", "org/x", "--dry-run"]) == 2
    assert "changed: README.md" in capsys.readouterr().err


class RecordingApi:
    """Stands in for huggingface_hub.HfApi: records the calls a publish makes."""

    def __init__(self):
        self.calls = []

    def create_repo(self, repo_id, **kwargs):
        self.calls.append(("create_repo", repo_id, kwargs))

    def upload_folder(self, **kwargs):
        self.calls.append(("upload_folder", kwargs["repo_id"], kwargs))

        class Commit:
            oid = "c0ffee"

        return Commit()

    def create_tag(self, repo_id, **kwargs):
        self.calls.append(("create_tag", repo_id, kwargs))


def test_publish_sends_the_planned_operations(tmp_path):
    root = _folder(tmp_path)
    api = RecordingApi()
    ops = publish.publish(root, "org/moral-bench", private=False, api=api)
    (create, repo, create_kw), (upload, _, upload_kw), (tag, _, tag_kw) = api.calls
    assert (create, repo, create_kw) == (
        "create_repo",
        "org/moral-bench",
        {"repo_type": "dataset", "private": False, "exist_ok": True},
    )
    assert upload == "upload_folder"
    assert upload_kw["allow_patterns"] == [op.path for op in ops if op.kind == "upload"]
    assert upload_kw["allow_patterns"] == [*sorted(FILES), "manifest.json"]
    assert upload_kw["repo_type"] == "dataset" and upload_kw["delete_patterns"] == ["*"]
    assert upload_kw["folder_path"] == str(root)
    assert tag == "create_tag" and tag_kw["tag"] == "v1.2.3" and tag_kw["revision"] == "c0ffee"


def test_publish_without_token_is_bad_input(tmp_path, monkeypatch):
    monkeypatch.delenv("HF_TOKEN", raising=False)
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))  # no saved login there
    monkeypatch.setattr("huggingface_hub.get_token", lambda: None)
    root = _folder(tmp_path / "ds")
    with pytest.raises(BadInput, match="no Hugging Face token: set HF_TOKEN"):
        publish.publish(root, "org/x")
    monkeypatch.setenv("HF_TOKEN", "hf_secret_value")
    assert publish.resolve_token() == "hf_secret_value"
