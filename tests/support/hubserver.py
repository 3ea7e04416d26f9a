"""A loopback Hugging Face Hub for tests: real huggingface_hub traffic, no network.

:class:`LoopbackHub` is a small threaded ``http.server`` on 127.0.0.1 (a free
port) holding model, dataset and space repositories in memory, with a git-like
history (every commit has a 40-hex id; branches point at commits). It answers
the routes huggingface_hub (checked against 2.7) calls for
``hf_hub_download``, ``snapshot_download``, ``create_repo``,
``upload_file``/``upload_folder``/``create_commit`` and the model mixin's
``push_to_hub``/``from_pretrained``:

=====================================================  ==============================
``GET  /api/whoami-v2``                                 a fixed user
``POST /api/repos/create`` / ``/api/repos/delete``      409 if it exists / 404 if not
``POST /api/validate-yaml``                             README front matter (PyYAML)
``GET  /api/{type}s/{repo}[/revision/{rev}]``           repo info: sha, siblings
``GET  /api/{type}s/{repo}/tree/{rev}[/{path}]``        ``?recursive=``
``POST /api/{type}s/{repo}/paths-info/{rev}``           form ``paths=``
``GET  /api/{type}s/{repo}/refs``                       branches
``GET  /api/{type}s/{repo}/commits/{rev}``              history, newest first
``POST /api/{type}s/{repo}/preupload/{rev}``            every file ``"regular"``
``POST /api/{type}s/{repo}/commit/{rev}``               ndjson: header, file, deletedFile,
                                                        deletedFolder
``HEAD|GET /[datasets/|spaces/]{repo}/resolve/{rev}/{path}``  ETag, X-Repo-Commit,
                                                        Content-Length, Range
=====================================================  ==============================

``{type}`` is ``model``, ``dataset`` or ``space``; ``{repo}`` is ``ORG/NAME``
(two segments; repo ids without a namespace are not served). Errors carry the
Hub's ``X-Error-Code`` (``RepoNotFound``, ``RevisionNotFound``,
``EntryNotFound``) so huggingface_hub raises its usual exceptions.

Because preupload answers ``"regular"`` for every file, contents travel
base64-encoded inside the commit call: no LFS or Xet endpoint is needed (a
real Hub would ask for LFS/Xet above ~10 MB; keep test files small). ETags
are git blob ids (sha1 of ``b"blob <size>\\0" + data``), as the Hub sends for
non-LFS files.

:func:`use_hub` points huggingface_hub at a server (or at nothing, offline)
for the duration of a ``with`` block: huggingface_hub reads ``HF_ENDPOINT``,
the cache path and ``HF_HUB_OFFLINE`` once, at import, into
``huggingface_hub.constants`` (and the module-level ``HfApi`` keeps its own
endpoint), so those are patched along with the environment.

Usage::

    with LoopbackHub() as hub, use_hub(hub.url, cache_dir=tmp_path / "cache"):
        hub.create_repo("org/data", repo_type="dataset")
        hub.commit("org/data", {"README.md": b"..."}, repo_type="dataset")
        path = huggingface_hub.snapshot_download("org/data", repo_type="dataset")
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import os
import re
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

__all__ = ["HubError", "LoopbackHub", "git_blob_oid", "use_hub"]

REPO_TYPES = ("model", "dataset", "space")
_URL_PREFIX = {"model": "", "dataset": "datasets/", "space": "spaces/"}
USER = "loopback-user"


def git_blob_oid(data: bytes) -> str:
    """The git blob id of ``data`` (what the Hub sends as ETag for regular files)."""
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def _now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S.000Z", time.gmtime())


class HubError(Exception):
    """An HTTP error answer: status, Hub error code, message."""

    def __init__(self, status: int, code: str | None, message: str, **headers: str) -> None:
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.headers = headers


@dataclass
class Commit:
    """One commit: the full tree after it (path → bytes)."""

    oid: str
    files: dict[str, bytes]
    title: str
    parent: str | None
    date: str


@dataclass
class Repo:
    """One in-memory repository."""

    repo_type: str
    repo_id: str
    private: bool
    commits: dict[str, Commit] = field(default_factory=dict)
    branches: dict[str, str] = field(default_factory=dict)
    created: str = field(default_factory=_now_iso)

    def resolve(self, revision: str) -> Commit:
        """A branch name or a full commit id → commit (404 RevisionNotFound otherwise)."""
        oid = self.branches.get(revision, revision)
        if oid in self.commits:
            return self.commits[oid]
        raise HubError(404, "RevisionNotFound", f"Invalid rev id: {revision}")


class _State:
    """All repositories, behind one lock (the server is threaded)."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.repos: dict[tuple[str, str], Repo] = {}

    def get(self, repo_type: str, repo_id: str) -> Repo:
        repo = self.repos.get((repo_type, repo_id))
        if repo is None:
            raise HubError(404, "RepoNotFound", "Repository not found")
        return repo

    def create(self, repo_type: str, repo_id: str, private: bool = False) -> Repo:
        with self.lock:
            if (repo_type, repo_id) in self.repos:
                raise HubError(409, None, f"You already created this {repo_type} repo")
            repo = Repo(repo_type, repo_id, private)
            # Like the Hub, a new repo has one commit (with a .gitattributes).
            initial = b"*.safetensors filter=lfs diff=lfs merge=lfs -text\n"
            self._commit(repo, {".gitattributes": initial}, [], [], "initial commit", "main")
            self.repos[(repo_type, repo_id)] = repo
            return repo

    def _commit(
        self,
        repo: Repo,
        added: Mapping[str, bytes],
        deleted_files: list[str],
        deleted_folders: list[str],
        title: str,
        branch: str,
    ) -> Commit:
        parent_oid = repo.branches.get(branch)
        if parent_oid is None and repo.branches:
            raise HubError(404, "RevisionNotFound", f"Invalid rev id: {branch}")
        files = dict(repo.commits[parent_oid].files) if parent_oid else {}
        for path in deleted_files:
            if path not in files:
                raise HubError(404, "EntryNotFound", f"A file with this name doesn't exist: {path}")
            del files[path]
        for folder in deleted_folders:
            prefix = folder.rstrip("/") + "/"
            doomed = [p for p in files if p.startswith(prefix)]
            if not doomed:
                raise HubError(
                    404, "EntryNotFound", f"A folder with this name doesn't exist: {folder}"
                )
            for path in doomed:
                del files[path]
        files.update(added)
        digest = hashlib.sha1()
        digest.update((parent_oid or "").encode() + title.encode())
        for path in sorted(files):
            digest.update(path.encode() + b"\0" + git_blob_oid(files[path]).encode())
        digest.update(str(time.time_ns()).encode())
        commit = Commit(digest.hexdigest(), files, title, parent_oid, _now_iso())
        repo.commits[commit.oid] = commit
        repo.branches[branch] = commit.oid
        return commit

    def commit(
        self,
        repo_type: str,
        repo_id: str,
        added: Mapping[str, bytes],
        deleted_files: list[str],
        deleted_folders: list[str],
        title: str,
        branch: str,
    ) -> Commit:
        with self.lock:
            return self._commit(
                self.get(repo_type, repo_id), added, deleted_files, deleted_folders, title, branch
            )


_REPO = r"(?P<repo>[^/]+/[^/]+)"
_API_REPO = rf"^/api/(?P<type>models|datasets|spaces)/{_REPO}"
_ROUTES: list[tuple[str, re.Pattern[str], str]] = [
    ("GET", re.compile(r"^/api/whoami-v2$"), "whoami"),
    ("POST", re.compile(r"^/api/repos/create$"), "create_repo"),
    ("POST", re.compile(r"^/api/repos/delete$"), "delete_repo"),
    ("POST", re.compile(r"^/api/validate-yaml$"), "validate_yaml"),
    ("GET", re.compile(_API_REPO + r"/tree/(?P<rev>[^/]+)(?:/(?P<path>.+))?$"), "tree"),
    ("POST", re.compile(_API_REPO + r"/paths-info/(?P<rev>[^/]+)$"), "paths_info"),
    ("GET", re.compile(_API_REPO + r"/refs$"), "refs"),
    ("GET", re.compile(_API_REPO + r"/commits/(?P<rev>[^/]+)$"), "commits"),
    ("POST", re.compile(_API_REPO + r"/preupload/(?P<rev>[^/]+)$"), "preupload"),
    ("POST", re.compile(_API_REPO + r"/commit/(?P<rev>[^/]+)$"), "commit"),
    ("GET", re.compile(_API_REPO + r"(?:/revision/(?P<rev>[^/]+))?$"), "info"),
    (
        "GET",
        re.compile(
            r"^/(?P<prefix>datasets/|spaces/)?" + _REPO + r"/resolve/(?P<rev>[^/]+)/(?P<path>.+)$"
        ),
        "resolve",
    ),
]


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server: _Server

    # -- plumbing ------------------------------------------------------------

    def log_message(self, format: str, *args: Any) -> None:
        pass  # keep test output clean; requests are recorded in hub.requests

    def _body(self) -> bytes:
        if self.headers.get("Transfer-Encoding", "").lower() == "chunked":
            chunks = []
            while True:
                size = int(self.rfile.readline().strip(), 16)
                if size == 0:
                    self.rfile.readline()
                    break
                chunks.append(self.rfile.read(size))
                self.rfile.readline()
            return b"".join(chunks)
        length = int(self.headers.get("Content-Length") or 0)
        return self.rfile.read(length) if length else b""

    def _send(
        self,
        status: int,
        body: bytes = b"",
        *,
        content_type: str = "application/json",
        headers: Mapping[str, str] | None = None,
        length: int | None = None,
    ) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body) if length is None else length))
        for key, value in (headers or {}).items():
            self.send_header(key, value)
        self.end_headers()
        if self.command != "HEAD" and body:
            self.wfile.write(body)

    def _json(self, status: int, payload: Any, headers: Mapping[str, str] | None = None) -> None:
        self._send(status, json.dumps(payload).encode(), headers=headers)

    def _dispatch(self, method: str) -> None:
        url = urlsplit(self.path)
        self.server.hub.requests.append((method, url.path))
        route_method = "GET" if method == "HEAD" else method
        body = self._body() if method in ("POST", "PUT") else b""
        try:
            for verb, pattern, name in _ROUTES:
                match = pattern.match(url.path)
                if verb == route_method and match:
                    groups = {k: unquote(v) for k, v in match.groupdict().items() if v is not None}
                    getattr(self, "_" + name)(groups, parse_qs(url.query), body)
                    return
            raise HubError(404, None, f"loopback hub has no route {method} {url.path}")
        except HubError as err:
            headers = {"X-Error-Message": err.message, **err.headers}
            if err.code:
                headers["X-Error-Code"] = err.code
            self._json(err.status, {"error": err.message}, headers)

    def do_GET(self) -> None:
        self._dispatch("GET")

    def do_HEAD(self) -> None:
        self._dispatch("HEAD")

    def do_POST(self) -> None:
        self._dispatch("POST")

    # -- helpers -------------------------------------------------------------

    @property
    def _state(self) -> _State:
        return self.server.hub.state

    def _repo(self, groups: Mapping[str, str]) -> Repo:
        repo_type = groups["type"][:-1] if "type" in groups else _type_from_prefix(groups)
        return self._state.get(repo_type, groups["repo"])

    def _url(self, repo: Repo) -> str:
        return f"{self.server.hub.url}/{_URL_PREFIX[repo.repo_type]}{repo.repo_id}"

    @staticmethod
    def _file_entry(path: str, data: bytes) -> dict[str, Any]:
        return {"type": "file", "path": path, "size": len(data), "oid": git_blob_oid(data)}

    @staticmethod
    def _dir_entry(path: str) -> dict[str, Any]:
        return {
            "type": "directory",
            "path": path,
            "size": 0,
            "oid": hashlib.sha1(path.encode()).hexdigest(),
        }

    # -- routes --------------------------------------------------------------

    def _whoami(self, groups: Mapping[str, str], query: Any, body: bytes) -> None:
        self._json(
            200,
            {
                "type": "user",
                "name": USER,
                "fullname": "Loopback User",
                "orgs": [],
                "auth": {
                    "type": "access_token",
                    "accessToken": {"displayName": "loopback", "role": "write"},
                },
            },
        )

    def _create_repo(self, groups: Mapping[str, str], query: Any, body: bytes) -> None:
        payload = json.loads(body or b"{}")
        repo_type = payload.get("type") or "model"
        if repo_type not in REPO_TYPES:
            raise HubError(400, None, f"unknown repo type {repo_type!r}")
        repo_id = f"{payload.get('organization') or USER}/{payload['name']}"
        private = payload.get("visibility") == "private" or bool(payload.get("private"))
        try:
            repo = self._state.create(repo_type, repo_id, private)
        except HubError as err:
            if err.status != 409:
                raise
            # Like the Hub, a conflict still tells where the repo is
            # (create_repo(exist_ok=True) reads "url" from this answer).
            existing = self._state.get(repo_type, repo_id)
            self._json(409, {"error": err.message, "url": self._url(existing)})
            return
        self._json(200, {"url": self._url(repo), "name": repo_id, "id": repo_id})

    def _delete_repo(self, groups: Mapping[str, str], query: Any, body: bytes) -> None:
        payload = json.loads(body or b"{}")
        repo_id = f"{payload.get('organization') or USER}/{payload['name']}"
        key = (payload.get("type") or "model", repo_id)
        with self._state.lock:
            if key not in self._state.repos:
                raise HubError(404, "RepoNotFound", "Repository not found")
            del self._state.repos[key]
        self._json(200, {})

    def _validate_yaml(self, groups: Mapping[str, str], query: Any, body: bytes) -> None:
        import yaml

        content = json.loads(body or b"{}").get("content", "")
        match = re.match(r"^---\r?\n(.*?)\r?\n---", content, re.S)
        errors = []
        if match:
            try:
                meta = yaml.safe_load(match.group(1))
                if meta is not None and not isinstance(meta, dict):
                    errors.append({"message": "metadata must be a mapping"})
            except yaml.YAMLError as err:
                errors.append({"message": f"invalid YAML: {err}"})
        self._json(400 if errors else 200, {"errors": errors, "warnings": []})

    def _info(self, groups: Mapping[str, str], query: Any, body: bytes) -> None:
        repo = self._repo(groups)
        commit = repo.resolve(groups.get("rev", "main"))
        siblings = [
            {"rfilename": path, "size": len(data), "blobId": git_blob_oid(data)}
            for path, data in sorted(commit.files.items())
        ]
        self._json(
            200,
            {
                "_id": hashlib.sha1(repo.repo_id.encode()).hexdigest()[:24],
                "id": repo.repo_id,
                "modelId": repo.repo_id,
                "author": repo.repo_id.split("/")[0],
                "sha": commit.oid,
                "private": repo.private,
                "disabled": False,
                "gated": False,
                "downloads": 0,
                "likes": 0,
                "tags": [],
                "siblings": siblings,
                "createdAt": repo.created,
                "lastModified": commit.date,
            },
        )

    def _tree(self, groups: Mapping[str, str], query: Mapping[str, list[str]], body: bytes) -> None:
        commit = self._repo(groups).resolve(groups["rev"])
        base = groups.get("path", "").strip("/")
        recursive = query.get("recursive", ["false"])[0].lower() in ("1", "true")
        prefix = base + "/" if base else ""
        if (
            base
            and base not in commit.files
            and not any(p.startswith(prefix) for p in commit.files)
        ):
            raise HubError(404, "EntryNotFound", f"{base} does not exist on {groups['rev']}")
        entries: dict[str, dict[str, Any]] = {}
        for path, data in sorted(commit.files.items()):
            if not path.startswith(prefix):
                continue
            rest = path[len(prefix) :].split("/")
            for depth in range(1, len(rest)):
                folder = prefix + "/".join(rest[:depth])
                if recursive or depth == 1:
                    entries.setdefault(folder, self._dir_entry(folder))
            if recursive or len(rest) == 1:
                entries[path] = self._file_entry(path, data)
        self._json(200, list(entries.values()))

    def _paths_info(self, groups: Mapping[str, str], query: Any, body: bytes) -> None:
        commit = self._repo(groups).resolve(groups["rev"])
        form = parse_qs(body.decode())
        out = []
        for path in form.get("paths", []):
            path = path.strip("/")
            if path in commit.files:
                out.append(self._file_entry(path, commit.files[path]))
            elif any(p.startswith(path + "/") for p in commit.files):
                out.append(self._dir_entry(path))
        self._json(200, out)

    def _refs(self, groups: Mapping[str, str], query: Any, body: bytes) -> None:
        repo = self._repo(groups)
        branches = [
            {"name": name, "ref": f"refs/heads/{name}", "targetCommit": oid}
            for name, oid in sorted(repo.branches.items())
        ]
        self._json(200, {"branches": branches, "tags": [], "converts": []})

    def _commits(self, groups: Mapping[str, str], query: Any, body: bytes) -> None:
        repo = self._repo(groups)
        commit: Commit | None = repo.resolve(groups["rev"])
        history = []
        while commit is not None:
            history.append(
                {
                    "id": commit.oid,
                    "title": commit.title,
                    "message": "",
                    "authors": [{"user": USER}],
                    "date": commit.date,
                }
            )
            commit = repo.commits[commit.parent] if commit.parent else None
        self._json(200, history)

    def _preupload(self, groups: Mapping[str, str], query: Any, body: bytes) -> None:
        repo = self._repo(groups)
        try:
            files = repo.resolve(groups["rev"]).files
        except HubError:
            files = {}  # a new branch: nothing exists yet
        payload = json.loads(body or b"{}")
        answer = [
            {
                "path": item["path"],
                "uploadMode": "regular",
                "shouldIgnore": False,
                "oid": git_blob_oid(files[item["path"]]) if item["path"] in files else None,
            }
            for item in payload.get("files", [])
        ]
        self._json(200, {"files": answer, "commitOid": None})

    def _commit(
        self, groups: Mapping[str, str], query: Mapping[str, list[str]], body: bytes
    ) -> None:
        repo = self._repo(groups)
        if query.get("create_pr", ["0"])[0] in ("1", "true"):
            raise HubError(400, None, "the loopback hub does not support pull requests")
        title = ""
        added: dict[str, bytes] = {}
        deleted_files: list[str] = []
        deleted_folders: list[str] = []
        for line in body.splitlines():
            if not line.strip():
                continue
            item = json.loads(line)
            key, value = item["key"], item["value"]
            if key == "header":
                title = value.get("summary", "")
            elif key == "file":
                if value.get("encoding", "base64") != "base64":
                    raise HubError(400, None, f"unsupported encoding {value.get('encoding')!r}")
                added[value["path"]] = base64.b64decode(value["content"])
            elif key == "deletedFile":
                deleted_files.append(value["path"])
            elif key == "deletedFolder":
                deleted_folders.append(value["path"])
            else:
                # lfsFile/xet never happen: preupload answers "regular" for everything.
                raise HubError(422, None, f"the loopback hub does not accept {key!r} operations")
        if not title:
            raise HubError(400, None, "commit summary is required")
        commit = self._state.commit(
            repo.repo_type,
            repo.repo_id,
            added,
            deleted_files,
            deleted_folders,
            title,
            groups["rev"],
        )
        self._json(
            200,
            {
                "success": True,
                "commitOid": commit.oid,
                "commitUrl": f"{self._url(repo)}/commit/{commit.oid}",
                "pullRequestUrl": None,
            },
        )

    def _resolve(self, groups: Mapping[str, str], query: Any, body: bytes) -> None:
        repo = self._repo(groups)
        commit = repo.resolve(groups["rev"])
        path = groups["path"]
        if path not in commit.files:
            raise HubError(404, "EntryNotFound", "Entry not found", **{"X-Repo-Commit": commit.oid})
        data = commit.files[path]
        headers = {
            "ETag": f'"{git_blob_oid(data)}"',
            "X-Repo-Commit": commit.oid,
            "Accept-Ranges": "bytes",
        }
        status, payload = 200, data
        match = re.fullmatch(r"bytes=(\d+)-(\d*)", self.headers.get("Range", ""))
        if match:
            start = int(match.group(1))
            end = int(match.group(2)) if match.group(2) else len(data) - 1
            payload = data[start : end + 1]
            status = 206
            headers["Content-Range"] = f"bytes {start}-{start + len(payload) - 1}/{len(data)}"
        self._send(status, payload, content_type="application/octet-stream", headers=headers)


def _type_from_prefix(groups: Mapping[str, str]) -> str:
    prefix = groups.get("prefix", "")
    return {"": "model", "datasets/": "dataset", "spaces/": "space"}[prefix]


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    hub: LoopbackHub


class LoopbackHub:
    """An in-memory Hub on ``http://127.0.0.1:<free port>``; a context manager.

    Attributes:
        url: the endpoint to give huggingface_hub (``HF_ENDPOINT``).
        requests: ``(method, path)`` of every request served, in order.
        state: the repositories (use the methods below to seed them).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.state = _State()
        self.requests: list[tuple[str, str]] = []
        self._server = _Server((host, port), _Handler)
        self._server.hub = self
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host!s}:{port}"

    def start(self) -> LoopbackHub:
        """Serve in a daemon thread."""
        if self._thread is None:
            # A short poll interval keeps stop() (and test teardown) quick.
            self._thread = threading.Thread(
                target=self._server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
            )
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the socket."""
        if self._thread is not None:
            self._server.shutdown()
            self._thread.join(timeout=5)
            self._thread = None
        self._server.server_close()

    def __enter__(self) -> LoopbackHub:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- seeding and inspection, without HTTP ------------------------------------

    def create_repo(self, repo_id: str, *, repo_type: str = "model", private: bool = False) -> None:
        """Create ``repo_id`` (``ORG/NAME``) with its initial commit."""
        self.state.create(repo_type, repo_id, private)

    def commit(
        self,
        repo_id: str,
        files: Mapping[str, bytes | str | Path],
        *,
        repo_type: str = "model",
        delete: tuple[str, ...] = (),
        message: str = "seed",
        branch: str = "main",
    ) -> str:
        """Commit ``files`` (bytes, text, or a local path to read) and return the commit id."""
        added = {}
        for path, value in files.items():
            if isinstance(value, Path):
                added[path] = value.read_bytes()
            elif isinstance(value, str):
                added[path] = value.encode()
            else:
                added[path] = value
        commit = self.state.commit(repo_type, repo_id, added, list(delete), [], message, branch)
        return commit.oid

    def files(
        self, repo_id: str, *, repo_type: str = "model", revision: str = "main"
    ) -> dict[str, bytes]:
        """The tree of ``repo_id`` at ``revision`` (path → bytes)."""
        with self.state.lock:
            return dict(self.state.get(repo_type, repo_id).resolve(revision).files)

    def head(self, repo_id: str, *, repo_type: str = "model", branch: str = "main") -> str:
        """The commit id ``branch`` points at."""
        with self.state.lock:
            return self.state.get(repo_type, repo_id).branches[branch]


# -- pointing huggingface_hub at a server -------------------------------------------


@contextlib.contextmanager
def use_hub(
    url: str | None,
    *,
    cache_dir: str | Path,
    offline: bool = False,
    token: str = "hf_loopback_token",
) -> Iterator[None]:
    """Point huggingface_hub at ``url`` with cache ``cache_dir`` inside the block.

    Sets ``HF_ENDPOINT``, ``HF_HUB_CACHE``, ``HF_TOKEN``, ``HF_HUB_OFFLINE``
    and ``HF_HUB_DISABLE_TELEMETRY`` in the environment *and* the values
    huggingface_hub already read from them at import; everything is restored
    on exit. ``url=None`` keeps an unroutable endpoint (``http://127.0.0.1:9``)
    so that a forgotten offline flag fails fast instead of reaching the network.
    """
    from huggingface_hub import constants, hf_api

    endpoint = (url or "http://127.0.0.1:9").rstrip("/")
    cache = str(cache_dir)
    env = {
        "HF_ENDPOINT": endpoint,
        "HF_HUB_CACHE": cache,
        "HF_TOKEN": token,
        "HF_HUB_OFFLINE": "1" if offline else "0",
        "HF_HUB_DISABLE_TELEMETRY": "1",
    }
    attrs: dict[str, Any] = {
        "ENDPOINT": endpoint,
        "HUGGINGFACE_CO_URL_TEMPLATE": endpoint + "/{repo_id}/resolve/{revision}/{filename}",
        "HF_HUB_CACHE": cache,
        "HF_HUB_OFFLINE": offline,
        "HF_HUB_DISABLE_TELEMETRY": True,
    }
    saved_env = {key: os.environ.get(key) for key in env}
    saved_attrs = {key: getattr(constants, key) for key in attrs}
    saved_api_endpoint = hf_api.api.endpoint
    # `datasets` copies the endpoint and offline flag into its own config at import;
    # when another test imported it first, those copies must be patched too.
    import datasets.config as ds_config

    ds_attrs: dict[str, Any] = {
        "HF_ENDPOINT": endpoint,
        "HUB_DATASETS_URL": endpoint + "/datasets/{repo_id}/resolve/{revision}/{path}",
        "HF_HUB_OFFLINE": offline,
    }
    saved_ds = {key: getattr(ds_config, key) for key in ds_attrs if hasattr(ds_config, key)}
    os.environ.update(env)
    for key, value in attrs.items():
        setattr(constants, key, value)
    for key, value in ds_attrs.items():
        setattr(ds_config, key, value)
    hf_api.api.endpoint = endpoint
    try:
        yield
    finally:
        for key, value in saved_ds.items():
            setattr(ds_config, key, value)
        for key, old in saved_env.items():
            if old is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = old
        for key, value in saved_attrs.items():
            setattr(constants, key, value)
        hf_api.api.endpoint = saved_api_endpoint
