"""Independent tasks, run serially or on Ray, with results keyed by their parameters.

A task is a module-level function applied to one picklable payload; its result is a JSON-ready
dict. :class:`ResultStore` keeps one file per finished task (``KEY.json``, written atomically,
sealed with its key and checksum: a damaged or edited one is reported and recomputed),
so a run that is interrupted — Ctrl-C, a crash, a lost cluster — resumes where it stopped:
:func:`run_tasks` skips every key already stored and never recomputes it.

Where tasks run (:func:`run_tasks`): ``workers=1`` runs them one after another in this
process, without importing Ray (debugging, machines without Ray); so does a single task when
neither ``workers`` nor a cluster is asked for. Otherwise on Ray: an existing
Ray session is used as it is (tests start one per module); else ``address`` (a flag) or
``$RAY_ADDRESS`` joins a cluster (:func:`cluster_address`: an unreachable one fails in seconds),
and with neither Ray starts a new local instance with ``workers`` CPUs (default: all of this
machine's cores). A worker process that dies (killed, out of memory) has
its task retried up to :data:`MAX_RETRIES` times by Ray; an exception raised *inside* a task is
not retried (it would fail again) and stops the run, with every finished result kept.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import sys
import warnings
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from t42_env.files import atomic_write, seal, sweep_stale_temporaries, unseal

MAX_RETRIES = 3
"""Ray re-runs a task whose worker process died this many times before giving up."""

Task = Callable[[Any], dict[str, Any]]

CONNECT_TIMEOUT = 3.0
"""s: how long :func:`cluster_address` waits for a cluster's port to accept a connection (Ray
itself retries an unreachable head for minutes before it gives up)."""
RAY_OWN_ADDRESSES = ("auto", "local")
"""Addresses whose meaning is Ray's own: ``auto`` joins the cluster ``ray start`` left running
on this machine (a ``ConnectionError`` at once if there is none), ``local`` starts a new one."""


def parameter_key(parameters: Mapping[str, Any]) -> str:
    """A stable hash (hex, 16 digits) of JSON-ready ``parameters``: floats rounded to 12
    digits, so 26·1e-3 and 0.026 are one key."""

    def canonical(v: Any) -> Any:
        if isinstance(v, float):
            return round(v, 12)
        if isinstance(v, Mapping):
            return {str(k): canonical(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [canonical(x) for x in v]
        return v

    text = json.dumps(canonical(parameters), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class ResultStore:
    """One JSON file per finished task in ``directory``: ``KEY.json`` holding the result,
    sealed with its key and checksum (:func:`t42_env.files.seal`). ``what`` names the results
    in the warning about a damaged file."""

    def __init__(self, directory: str | os.PathLike[str], what: str = "a stored result") -> None:
        self.directory = Path(directory)
        self.what = what
        self.directory.mkdir(parents=True, exist_ok=True)
        sweep_stale_temporaries(self.directory, "*.json")  # a killed driver's half-written file

    def path(self, key: str) -> Path:
        return self.directory / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        """The stored result of ``key``; ``None`` if there is none, or — with a warning — if
        its file is unreadable, not sealed for ``key`` or fails its checksum (a file is only
        ever written whole, so someone damaged or edited it): it is then computed again."""
        path = self.path(key)
        try:
            text = path.read_text()
        except FileNotFoundError:
            return None
        except OSError as exc:
            return self._unusable(path, exc.strerror or str(exc))
        try:
            result = unseal(json.loads(text), key)
        except ValueError as exc:  # JSONDecodeError included
            return self._unusable(path, str(exc).splitlines()[0])
        if not isinstance(result, dict):
            return self._unusable(path, "not a result mapping")
        return result

    def _unusable(self, path: Path, reason: str) -> None:
        warnings.warn(f"recomputing {self.what}: stored file {path} unusable ({reason})",
                      stacklevel=3)
        return None

    def put(self, key: str, result: Mapping[str, Any]) -> None:
        with atomic_write(self.path(key)) as tmp:
            tmp.write_text(json.dumps(seal(key, dict(result)), indent=1, allow_nan=True))


def ray_module() -> Any:
    """``ray``, or a ``ValueError`` saying how to install it or run without it."""
    try:
        import ray
    except ImportError:
        raise ValueError("Ray is not installed: `pip install -e '.[ray]'` (included in "
                         "`bash scripts/bootstrap.sh`), or run serially with --workers 1"
                         ) from None
    return ray


HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
"""An HTTP/2 client's connection preface and an empty SETTINGS frame: a gRPC server (Ray's GCS
and its Ray Client server both are) answers with a SETTINGS frame of its own."""


def cluster_address(address: str | None) -> str | None:
    """The Ray cluster to join: ``address`` (the ``--address`` flag), else ``$RAY_ADDRESS``,
    else ``None`` (start Ray locally). A concrete address, ``HOST:PORT`` (the head's GCS port,
    6379 by default) or ``ray://HOST:PORT`` (its Ray Client server, 10001), must accept a TCP
    connection and answer as a gRPC server does within :data:`CONNECT_TIMEOUT` s, else a
    ``ValueError`` naming it — checked before Ray is asked to connect, so a typo or another
    service's port costs seconds, not Ray's minutes of retries. ``auto`` and ``local``
    (:data:`RAY_OWN_ADDRESSES`) go to Ray as they are, and so does ``NAME://…`` where ``NAME``
    is an installed Ray client module; ``http(s)://`` (a dashboard, for job submission, not
    for joining) and other schemes are refused."""
    import importlib.util

    source = "--address"
    if not address:
        address, source = os.environ.get("RAY_ADDRESS") or None, "$RAY_ADDRESS"
    if address is None or address in RAY_OWN_ADDRESSES:
        return address
    forms = "expected HOST:PORT, ray://HOST:PORT, auto or local"
    scheme, sep, rest = address.rpartition("://")
    if sep and scheme != "ray":
        if scheme in ("http", "https"):
            raise ValueError(f"{source} {address}: an {scheme}:// address is a Ray dashboard's "
                             f"(job submission), not a cluster to join; {forms}")
        if not (scheme.isidentifier() and importlib.util.find_spec(scheme) is not None):
            raise ValueError(f"{source} {address}: no Ray client module {scheme!r} is "
                             f"installed; {forms}")
        return address  # another Ray client module's address: Ray knows its form
    host, port = _host_port(rest)
    if port is None:
        raise ValueError(f"{source} {address}: {forms}")
    what = "Ray Client server" if sep else "Ray head (GCS)"
    try:
        with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT) as sock:
            try:
                sock.sendall(HTTP2_PREFACE)
                reply = sock.recv(9)
            except OSError:
                reply = b""
    except OSError as exc:
        reason = ("unknown host" if isinstance(exc, socket.gaierror)
                  else f"no answer within {CONNECT_TIMEOUT:g} s" if isinstance(exc, TimeoutError)
                  else (exc.strerror or str(exc)).lower())
        raise ValueError(f"{source} {address}: no Ray cluster reachable at {host}:{port} "
                         f"({reason}); is its head running (`ray start --head`)?") from None
    if not (len(reply) >= 4 and reply[3] == 4):  # 4: an HTTP/2 SETTINGS frame
        raise ValueError(f"{source} {address}: {host}:{port} accepts connections but is not a "
                         f"{what}: it does not answer as gRPC does (the head's GCS port is "
                         "6379 by default, its Ray Client port 10001)")
    return address


def _host_port(text: str) -> tuple[str, int | None]:
    """``HOST:PORT`` or ``[IPv6]:PORT`` split; the port ``None`` if missing or not in
    [1, 65535]."""
    host, sep, port = text.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not (sep and host and port.isdigit() and 1 <= int(port) <= 65535):
        return text, None
    return host, int(port)


@contextmanager
def ray_session(workers: int | None, address: str | None) -> Iterator[Any]:
    """The Ray module with a running session: an existing one as it is; else joined at
    ``address`` / ``$RAY_ADDRESS`` (:func:`cluster_address`), or a new local one with
    ``workers`` CPUs (``None``: all cores). A session started here is shut down on exit."""
    ray = ray_module()
    if ray.is_initialized():
        yield ray
        return
    # No address is "local", not Ray's default: that would join whatever cluster a `ray start`
    # left on this machine, whose CPUs are not --workers.
    address = cluster_address(address) or "local"
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True}
    if address == "local":
        kwargs["num_cpus"] = workers or os.cpu_count() or 1
    try:
        ray.init(address=address, **kwargs)
    except ConnectionError as exc:
        raise ValueError(f"--address {address}: cannot join the Ray cluster ({exc})") from exc
    try:
        yield ray
    finally:
        ray.shutdown()


def run_tasks(
    fn: Task,
    payloads: Mapping[str, Any],
    store: ResultStore | None,
    *,
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    desc: str = "tasks",
    on_result: Callable[[str, dict[str, Any]], None] | None = None,
) -> dict[str, dict[str, Any]]:
    """``fn(payload)`` for every key of ``payloads`` not yet in ``store``, each result stored
    as it arrives; returns every key's result (stored and new), in the order of ``payloads``.
    ``store=None``: nothing is stored (the tasks keep their own record, e.g. model files).
    ``progress``: a bar on stderr counting tasks done / total, with an ETA. ``on_result``
    is called for each newly computed result."""
    from tqdm.auto import tqdm

    results = ({k: r for k in payloads if (r := store.get(k)) is not None}
               if store is not None else {})
    todo = [k for k in payloads if k not in results]
    bar = tqdm(total=len(payloads), initial=len(results), desc=desc, unit="task",
               disable=not progress, file=sys.stderr, dynamic_ncols=True)

    def finish(key: str, result: dict[str, Any]) -> None:
        if store is not None:
            store.put(key, result)
        results[key] = result
        if on_result is not None:
            on_result(key, result)
        bar.update()

    # One task and no cluster asked for: starting Ray would only cost seconds.
    alone = (len(todo) == 1 and workers is None and not address
             and not os.environ.get("RAY_ADDRESS"))
    try:
        if todo and (workers == 1 or alone):
            for key in todo:
                finish(key, fn(payloads[key]))
        elif todo:
            with ray_session(workers, address) as ray:
                remote = ray.remote(max_retries=MAX_RETRIES, num_cpus=1)(fn)
                pending = {remote.remote(payloads[k]): k for k in todo}
                while pending:
                    ready, _ = ray.wait(list(pending), num_returns=1)
                    for ref in ready:
                        finish(pending.pop(ref), ray.get(ref))
    finally:
        bar.close()
    return {k: results[k] for k in payloads}

