"""Publish a verified dataset folder to the Hugging Face hub and tag its version.

A publish is three operations (the pure `operations`, from the manifest): create the dataset
repo, upload exactly the manifest's files plus manifest.json in one commit (remote files not in
the folder are deleted, so stale shards cannot leak into the split globs), and tag it
`v<dataset version>` (`load_dataset(repo, revision="v1.0.0")`). A folder that fails `verify` is
refused; the token (HF_TOKEN or the hub login) is never printed or recorded.
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from moral_bench.builders.folder import SEMVER
from moral_bench.builders.verify import require_verified
from moral_bench.errors import BadInput
from moral_bench.spec import MANIFEST_FILE

REPO_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*/[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class Operation:
    """One hub operation: create_repo (`private`), upload (folder-relative `path`, its `bytes` and
    `sha256`) or create_tag (`tag`, on the upload's commit)."""

    kind: str
    repo: str
    path: str | None = None
    bytes: int | None = None
    sha256: str | None = None
    private: bool | None = None
    tag: str | None = None

    def describe(self) -> str:
        if self.kind == "create_repo":
            return f"create_repo  {self.repo} (dataset, {'private' if self.private else 'public'}, exist_ok)"
        if self.kind == "upload":
            return f"upload       {self.path} ({self.bytes} bytes, sha256 {self.sha256})"
        return f"create_tag   {self.tag} on the upload commit of {self.repo}"


def check_repo_id(repo: str) -> str:
    if not isinstance(repo, str) or not REPO_ID.match(repo) or ".." in repo:
        raise BadInput(f"--repo must be ORG/NAME (letters, digits, '-', '_', '.'), got {repo!r}")
    return repo


def default_tag(manifest: Mapping) -> str:
    version = manifest.get("dataset_version")
    if not isinstance(version, str) or not SEMVER.match(version):
        raise BadInput(
            f'{MANIFEST_FILE}: "dataset_version" must be a semantic version, got {version!r}; rebuild the folder'
        )
    return f"v{version}"


def check_tag(tag: str) -> str:
    if not isinstance(tag, str) or not tag.startswith("v") or not SEMVER.match(tag[1:]):
        raise BadInput(f"--tag must be v followed by a semantic version (e.g. v1.0.0), got {tag!r}")
    return tag


def operations(
    manifest: Mapping, manifest_bytes: bytes, repo: str, tag: str | None = None, private: bool = False
) -> list[Operation]:
    """The exact operations a publish sends, in order: create_repo, one upload per file (sorted
    by path, manifest.json last), create_tag. `manifest_bytes` is manifest.json as on disk."""
    check_repo_id(repo)
    tag = check_tag(tag) if tag is not None else default_tag(manifest)
    ops = [Operation("create_repo", repo, private=bool(private))]
    for path in sorted(manifest["files"]):
        entry = manifest["files"][path]
        ops.append(Operation("upload", repo, path=path, bytes=int(entry["bytes"]), sha256=entry["sha256"]))
    digest = hashlib.sha256(manifest_bytes).hexdigest()
    ops.append(Operation("upload", repo, path=MANIFEST_FILE, bytes=len(manifest_bytes), sha256=digest))
    ops.append(Operation("create_tag", repo, tag=tag))
    return ops


def plan(folder: str | Path, repo: str, tag: str | None = None, private: bool = False) -> list[Operation]:
    """Verify `folder` (DatasetError if it fails) and return its publish operations."""
    manifest = require_verified(folder)
    return operations(manifest, (Path(folder) / MANIFEST_FILE).read_bytes(), repo, tag, private)


def resolve_token() -> str:
    """HF_TOKEN, else the token saved by `hf auth login`; BadInput when there is none."""
    token = os.environ.get("HF_TOKEN")
    if not token:
        from huggingface_hub import get_token

        token = get_token()
    if not token:
        raise BadInput("no Hugging Face token: set HF_TOKEN or run `hf auth login` (or use --dry-run)")
    return token


def publish(
    folder: str | Path,
    repo: str,
    tag: str | None = None,
    private: bool = False,
    dry_run: bool = False,
    api=None,
) -> list[Operation]:
    """Publish a verified folder (create the repo, upload the files, tag the commit) through `api`
    (default: HfApi with the resolved token); returns the operations, only computed with dry_run."""
    ops = plan(folder, repo, tag, private)
    if dry_run:
        return ops
    if api is None:
        from huggingface_hub import HfApi

        api = HfApi(token=resolve_token())
    create, *uploads, tagging = ops
    message = f"moral-bench dataset {tagging.tag}"
    api.create_repo(repo, repo_type="dataset", private=create.private, exist_ok=True)
    commit = api.upload_folder(
        repo_id=repo,
        folder_path=str(folder),
        repo_type="dataset",
        allow_patterns=[op.path for op in uploads],
        delete_patterns=["*"],
        commit_message=message,
    )
    revision = getattr(commit, "oid", None)
    api.create_tag(repo, tag=tagging.tag, tag_message=message, revision=revision, repo_type="dataset")
    return ops
