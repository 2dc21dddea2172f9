"""Zenoh in one place: sessions, request/reply, publications, liveliness.

Conventions (docs/protocol.md): payloads are UTF-8 JSON; a reply is either the
answer's JSON or a ``reply_err`` whose payload is ``{"error": {"code", "field",
"message"}}``. A reply that carries arrays (RIRs) has their raw bytes as its
payload, in shared memory where both ends are on one host, and its JSON as the
attachment: Zenoh hands a shared-memory payload over without copying it through
the link, an attachment it always copies.

Commands and reads: a verb that changes anything (``command=True``) acts only on a
query for exactly its own key whose payload is a JSON object; any other query
reaching it (``roomhear/**``, an empty payload) is answered ``not_a_command`` and
its handler never runs. Reads answer wildcards. An exploratory ``get`` can then
never move a motor, start a mission or release a latch.

Zenoh's callback only queues a query, and a worker thread per queryable
answers it, so a slow handler cannot block the session (nor one that waits on
Zenoh deadlock it) and one driver's commands run in order.
(Workers wait on a Python queue, not on Zenoh's channel receivers, which
would have to poll for signals and contend for the GIL.)

With ``ROOMHEAR_TRACE`` set to a directory, every process appends a line per
query event to ``<dir>/<pid>.trace`` (``trace``): what ``bench/hop_trace.py``
turns into where a sweep's time goes between the processes.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import re
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh
from pydantic import BaseModel, ValidationError
from zenoh.shm import GarbageCollect, ShmProvider

from roomhear_svc.contracts import keys

DEFAULT_TIMEOUT_S = 10.0
LEASE_MS = 1500
SHM_POOL_BYTES = 4 << 20  # a service's shared memory for replies: ~13 sets of RIRs in flight
SHM_MIN_BYTES = 16 << 10  # below this a copy costs less than a buffer
TRACE_ENV = "ROOMHEAR_TRACE"
_trace_files: dict[str, Any] = {}
_trace_lock = threading.Lock()


def trace(event: str, key_expr: Any) -> None:
    """Log ``<monotonic ns> <event> <key> <thread>`` to ``$ROOMHEAR_TRACE/<pid>.trace``, if set.

    Events: a caller's ``ask`` (just before the query goes out) and ``answered``; a
    service's ``in`` (Zenoh handed the query over) and ``start``/``end`` of its handler
    (``end``: the reply goes out next). Each is logged before what it names can be seen
    elsewhere, so causes precede effects across processes: all of a machine's processes
    share CLOCK_MONOTONIC, and their logs merge into one timeline. Unset, it costs an
    environment lookup.
    """
    d = os.environ.get(TRACE_ENV)
    if not d:
        return
    t = time.monotonic_ns()
    with _trace_lock:
        f = _trace_files.get(d)
        if f is None:
            f = _trace_files[d] = open(os.path.join(d, f"{os.getpid()}.trace"), "a", buffering=1)  # noqa: SIM115
        f.write(f"{t} {event} {key_expr} {threading.current_thread().name}\n")


key = keys.verb
alive_key = keys.alive


TLS_DIR_ENV = "ROOMHEAR_TLS_DIR"  # a client's certificates (deploy/zenoh/make-certs.sh's folder) ...
TLS_ROLE_ENV = "ROOMHEAR_TLS_ROLE"  # ... and which of them it is (default: operator)


@dataclass(frozen=True)
class Tls:
    """Mutual TLS as one role: ``<dir>/ca.pem`` and the role's ``<role>.pem``, ``<role>-key.pem``.

    Every service connects with a certificate of its own (its common name is its role), so the
    router's access control can give each only its own keys (deploy/zenoh/router-tls-acl.json5)."""

    dir: str
    role: str

    @classmethod
    def of(cls, folder: str | None, role: str) -> Tls | None:
        """``role``'s certificates in ``folder`` (a rig's ``zenoh.tls_dir``); None without a folder."""
        return cls(folder, role) if folder else None

    @classmethod
    def from_env(cls, role: str = "operator") -> Tls | None:
        d = os.environ.get(TLS_DIR_ENV)
        return cls(d, os.environ.get(TLS_ROLE_ENV, role)) if d else None


def config(
    mode: str = "client",
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    extra: str | None = None,
    wait: bool = False,
    tls: Tls | None = None,
) -> zenoh.Config:
    """A Zenoh config with explicit endpoints and multicast scouting off (these machines have no multicast).

    ``wait``: a service waits for its router instead of failing at start-up (a
    one-shot command line tool should fail and say so). ``tls``: connect with that role's
    certificate; a client connecting to a ``tls/`` endpoint without one takes ``$ROOMHEAR_TLS_DIR``'s
    (as ``$ROOMHEAR_TLS_ROLE``, default operator).
    """
    for option, endpoints in (("connect", connect), ("listen", listen)):
        for e in endpoints or []:
            if (why := endpoint_problem(e, option == "listen")) is not None:
                raise LinkError(f"--{option} {e}: {why}")
    cfg = zenoh.Config.from_file(extra) if extra else zenoh.Config()
    if tls is None and any(e.startswith("tls/") for e in connect or []):
        tls = Tls.from_env()
    if tls is not None:
        d = os.path.abspath(tls.dir)
        for k, v in (
            ("root_ca_certificate", f"{d}/ca.pem"),
            ("connect_private_key", f"{d}/{tls.role}-key.pem"),
            ("connect_certificate", f"{d}/{tls.role}.pem"),
        ):
            cfg.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
        cfg.insert_json5("transport/link/tls/enable_mtls", "true")
        cfg.insert_json5("transport/link/tls/verify_name_on_connect", "false")
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    # A peer that vanishes without closing its link (cable, power) is declared gone
    # after the lease: 1.5 s instead of Zenoh's 10 s, so liveliness notices within 2 s.
    cfg.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    if wait:
        cfg.insert_json5("connect/timeout_ms", "-1")
        cfg.insert_json5("connect/exit_on_failure", "false")
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    return cfg


_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")


def endpoint_problem(endpoint: str, listen: bool = False) -> str | None:
    """Why ``endpoint`` is not one this project's endpoints are (None: it is): checked before Zenoh
    sees it, whose own message is a Rust location, not advice. A listener may take port 0 (any)."""
    m = _ENDPOINT.match(endpoint)
    if m is None:
        if endpoint.startswith("unixsock-stream/"):
            return None
        return "not a Zenoh endpoint: the form is PROTOCOL/HOST:PORT, e.g. tcp/127.0.0.1:7447"
    low = 0 if listen else 1
    if not low <= int(m.group(3)) <= 65535:
        return f"the port must be in [{low}, 65535], got {m.group(3)}"
    return None


class LinkError(ConnectionError):
    """A session that could not be opened: nothing listens at the endpoint, or its port is taken."""


def _link_failure(cfg: zenoh.Config, exc: Exception) -> LinkError:
    text = str(exc)
    try:
        connect = json.loads(cfg.get_json("connect/endpoints"))
    except Exception:  # a config we cannot read back: the message says less
        connect = []
    bound = re.search(r"bound to (\S+?):?\s*\[", text)
    where = bound.group(1) if bound else "the listen endpoint"
    if "Unable to connect" in text:
        return LinkError(f"cannot connect to {', '.join(connect)}: nothing answers there (is `roomhear up` running?)")
    if "Address already in use" in text:
        return LinkError(f"cannot listen on {where}: the port is in use (another roomhear up? give another port)")
    if "Cannot assign requested address" in text:
        return LinkError(f"cannot listen on {where}: that address is not this machine's")
    return LinkError(f"cannot open a Zenoh session: {text.split(' at /')[0]}")


@contextmanager
def session(cfg: zenoh.Config) -> Iterator[zenoh.Session]:
    try:
        s = zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise _link_failure(cfg, exc) from exc
    try:
        yield s
    finally:
        s.close()


@dataclass
class RemoteError(RuntimeError):
    """A structured error reply: ``code`` (invalid_request, fault, busy, ...), ``field`` (or None), ``message``."""

    code: str
    message: str
    field: str | None = None

    def __str__(self) -> str:
        return f"{self.code}: {self.field + ': ' if self.field else ''}{self.message}"


class NoReply(TimeoutError):
    pass


def error_payload(code: str, message: str, field: str | None = None) -> bytes:
    return json.dumps({"error": {"code": code, "field": field, "message": message}}).encode()


_LEADING_FIELD = re.compile(r"^(?:Value error, )?([a-z_][a-z0-9_]*)(?:\[\d+\])?:")


def validation_error(exc: ValidationError) -> bytes:
    """The first problem of a pydantic error, with the field path named (``extensions_m.2``).

    A check across fields (a model validator) has no location of its own; by
    our convention its message starts with the field it blames
    (``dx_m: the step length ...``), and that name is reported.
    """
    first = exc.errors()[0]
    msg = first.get("msg", str(exc))
    loc = first.get("loc", ())
    field = (".".join(str(p) for p in loc) or '""') if loc else None  # '""': a key that is the empty string
    if first.get("type") == "json_invalid":  # the payload as a whole is not JSON: no field inside it to blame
        field = "payload"
    if field is None and (m := _LEADING_FIELD.match(msg)):
        field = m.group(1)
    return error_payload("invalid_request", msg, field)


COMMAND_RULE = "a command acts only on a query for exactly its key (no * or **) with a JSON object as payload"

# What any request may be, checked before anything parses it. Every request of the protocol is a few
# hundred bytes of flat JSON (a mission's config with a room's polygon is the largest, a few KiB), so
# these bounds refuse nothing real, and they keep a hostile payload from costing memory or from
# reaching a parser limit that raises (Python's int of 4300 digits, its recursion limit).
MAX_REQUEST_BYTES = 256 << 10
MAX_JSON_DEPTH = 32
MAX_NUMBER_CHARS = 64
MAX_QUEUED = 32  # queries waiting for one verb's worker; past it the query is answered ``busy`` at once
_OPEN, _CLOSE = np.frombuffer(b"[{", np.uint8), np.frombuffer(b"]}", np.uint8)
_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"')
_LONG_NUMBER = re.compile(rb"[-+0-9.eE]{%d,}" % (MAX_NUMBER_CHARS + 1))


def payload_problem(payload: bytes) -> str | None:
    """Why ``payload`` is refused unparsed (too large, nested too deep, a number too long), or None.

    Linear in the payload and never recursive: strings are blanked by one regular expression (a
    bracket inside a string is not nesting), then the depth is the running sum of brackets.
    """
    if len(payload) > MAX_REQUEST_BYTES:
        return f"payload: {len(payload)} bytes, at most {MAX_REQUEST_BYTES} allowed"
    if not payload:
        return None
    bare = _STRING.sub(b'""', payload)
    if _LONG_NUMBER.search(bare):
        return f"payload: a number of more than {MAX_NUMBER_CHARS} characters"
    b = np.frombuffer(bare, np.uint8)
    steps = np.isin(b, _OPEN).astype(np.int32) - np.isin(b, _CLOSE).astype(np.int32)
    if steps.any() and int(np.cumsum(steps).max()) > MAX_JSON_DEPTH:
        return f"payload: JSON nested more than {MAX_JSON_DEPTH} deep"
    return None


def loads(payload: bytes) -> Any:
    """JSON of a request, bounded first (``payload_problem``): ValueError for anything unreadable."""
    why = payload_problem(payload)
    if why is not None:
        raise ValueError(why)
    try:
        return json.loads(payload)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise ValueError(f"payload is not JSON: {exc}") from None


def command_refusal(own_key: str, query_key: str, payload: bytes) -> bytes | None:
    """The ``not_a_command`` error for a query a command must not act on, or None: it may act."""
    if query_key != own_key:
        return error_payload("not_a_command", f"{COMMAND_RULE}; this query was for {query_key!r}, not {own_key!r}")
    try:
        obj = loads(payload) if payload else None
    except ValueError:
        obj = None
        what = "not JSON"
    else:
        what = "empty" if not payload else f"a JSON {type(obj).__name__}"
    if not isinstance(obj, dict):
        return error_payload("not_a_command", f"{COMMAND_RULE}; the payload is {what}")
    return None


def handle(handler: Handler, payload: bytes) -> tuple[bool, bytes | Answer]:
    """Run a handler the way a service does: ``(True, answer)`` or ``(False, structured error)``."""
    why = payload_problem(payload)
    if why is not None:
        return False, error_payload("invalid_request", why.split(": ", 1)[1], "payload")
    try:
        return True, handler(payload)
    except ValidationError as exc:
        return False, validation_error(exc)
    except RemoteError as exc:
        return False, error_payload(exc.code, exc.message, exc.field)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        return False, error_payload("invalid_request", f"payload is not JSON: {exc}")
    except Exception as exc:  # a fault of the backend: reported, the service lives on
        return False, error_payload("fault", f"{type(exc).__name__}: {exc}")


@dataclass(frozen=True)
class Answer:
    """A reply's JSON and the raw bytes of its arrays (on the wire: the attachment and the payload)."""

    payload: bytes
    data: bytes | None = None


Handler = Callable[[bytes], "bytes | Answer"]


@dataclass(frozen=True)
class _Command:
    """A command's handler behind its guard: it sees only the queries ``command_refusal`` lets through."""

    key: str
    handler: Handler

    def __call__(self, payload: bytes) -> bytes | Answer:  # direct calls (tests) carry no key: exact
        return self.handler(payload)

    def answer(self, query_key: str, payload: bytes) -> tuple[bool, bytes | Answer]:
        refused = command_refusal(self.key, query_key, payload)
        return (False, refused) if refused is not None else handle(self.handler, payload)


class Service:
    """Serve queryables from worker threads; publish; hold a liveliness token. Close to undeclare all."""

    def __init__(self, s: zenoh.Session, robot: str, name: str) -> None:
        self.session = s
        self.robot = robot
        self.name = name
        self._queryables: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._token: Any = None
        self._stop = threading.Event()
        self._shm: ShmProvider | None = None
        self._shm_failed = False
        self._token_lock = threading.Lock()
        self.restarts = 0  # workers replaced after dying (``_worker``)

    def serve(self, verb: str, handler: Handler, key_expr: str | None = None, command: bool = False) -> None:
        """Answer ``verb`` with ``handler``, on a worker thread of the verb's own. ``command``: the verb
        changes something, so it acts only on an exact-key query with a JSON object (``command_refusal``).

        Zenoh's callback refuses at once, without queueing, a payload over ``MAX_REQUEST_BYTES`` and a
        query that finds ``MAX_QUEUED`` already waiting (``busy``): a flood costs no memory."""
        k = key_expr or key(self.robot, self.name, verb)
        if command:
            handler = _Command(k, handler)
        inbox: queue.Queue[Any] = queue.Queue(MAX_QUEUED)

        def later(q: Any) -> None:
            trace("in", k)
            size = len(q.payload) if q.payload is not None else 0
            try:
                if size > MAX_REQUEST_BYTES:
                    why = f"{size} bytes, at most {MAX_REQUEST_BYTES}"
                    q.reply_err(error_payload("invalid_request", why, "payload"))
                else:
                    inbox.put_nowait(q)
            except queue.Full:
                q.reply_err(error_payload("busy", f"{MAX_QUEUED} queries are already waiting for {k}; try again"))
            except zenoh.ZError:  # the querier is gone: nobody to tell
                pass

        q = self.session.declare_queryable(k, later)
        self._queryables.append((q, inbox))
        self._start_worker(verb, inbox, handler)

    def waiting(self) -> int:
        """Queries waiting for their verb's worker, over every verb: how deep a flood reached."""
        return sum(inbox.qsize() for _, inbox in self._queryables)

    def _start_worker(self, verb: str, inbox: queue.Queue[Any], handler: Handler) -> None:
        t = threading.Thread(target=self._worker, args=(verb, inbox, handler), name=f"{self.name}/{verb}", daemon=True)
        t.start()
        self._threads.append(t)

    def _worker(self, verb: str, inbox: queue.Queue[Any], handler: Handler) -> None:
        """``_loop``, and if it ever ends other than by ``close``, a new worker in its place.

        No handler's exception reaches here (``handle`` makes each an error reply, ``_answer`` the rest),
        so this is the last line: a ``BaseException`` a backend raised, a bug of ours. While the worker is
        replaced the service's liveliness token is withdrawn, so a watcher sees the service go and return
        (``restarts`` counts it) instead of a service that looks alive and answers nothing."""
        try:
            self._loop(inbox, handler)
        except BaseException as exc:  # noqa: BLE001 - the worker must outlive anything a query brings
            if self._stop.is_set():
                return
            logging.getLogger(f"roomhear.{self.name}").error("worker %s died (%r): restarting it", verb, exc)
            with self._token_lock:
                self.restarts += 1
                had_token = self._token is not None
                if had_token:
                    self._token.undeclare()
                    self._token = None
            self._start_worker(verb, inbox, handler)
            if had_token:
                self.alive()

    def _loop(self, inbox: queue.Queue[Any], handler: Handler) -> None:
        while True:
            query = inbox.get()
            if query is None:  # closed
                return
            self._answer(query, handler)

    def _answer(self, query: Any, handler: Handler) -> None:
        with query:
            k = query.key_expr
            trace("start", k)
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                ok, out = (
                    handle(handler, payload) if not isinstance(handler, _Command) else handler.answer(str(k), payload)
                )
            except Exception as exc:  # handle() catches a handler's; this is one of the guard's own
                ok, out = False, error_payload("fault", f"{type(exc).__name__}: {exc}")
            trace("end", k)
            try:
                if not ok:
                    assert isinstance(out, bytes)
                    query.reply_err(out)
                elif isinstance(out, Answer) and out.data is not None:
                    query.reply(query.key_expr, self._shared(out.data), attachment=out.payload)
                elif isinstance(out, Answer):
                    query.reply(query.key_expr, out.payload)
                else:
                    query.reply(query.key_expr, out)
            except zenoh.ZError as exc:  # the querier gave up (a timeout): the next query is served as usual
                logging.getLogger(f"roomhear.{self.name}").info("reply to %s not sent: %s", k, exc)

    def _shared(self, data: bytes) -> Any:
        """``data`` in a shared-memory buffer (the bytes themselves when small, or when the pool is
        full or the platform has none: the receiver reads the same either way)."""
        if len(data) < SHM_MIN_BYTES or self._shm_failed:
            return data
        if self._shm is None:
            try:
                self._shm = ShmProvider.default_backend(SHM_POOL_BYTES)
            except zenoh.ZError:  # no shared memory on this platform: never ask again
                self._shm_failed = True
                return data
        try:
            buf = self._shm.alloc(len(data), GarbageCollect())
        except zenoh.ZError:  # every buffer still held by readers
            return data
        buf[:] = data
        return buf

    def alive(self) -> None:
        with self._token_lock:
            self._token = self.session.liveliness().declare_token(alive_key(self.robot, self.name))

    def publisher(self, verb: str) -> Any:
        return self.session.declare_publisher(key(self.robot, self.name, verb))

    def close(self) -> None:
        self._stop.set()
        for q, inbox in self._queryables:
            q.undeclare()
            inbox.put(None)
        for t in list(self._threads):
            t.join(5.0)
        with self._token_lock:
            if self._token is not None:
                self._token.undeclare()
                self._token = None


def send_estop(s: zenoh.Session, robot: str) -> None:
    """The emergency stop, as no congestion may drop it: express (not batched), real-time priority,
    blocking congestion control (a default put is dropped when the link's queue is full). The key
    alone trips: every driver ignores the payload, so none is sent."""
    s.put(
        keys.estop(robot),
        b"",
        express=True,
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.BLOCK,
    )


def wait_alive(s: Any, robot: str, names: list[str], timeout_s: float) -> list[str]:
    """Names of ``robot``'s services still without a liveliness token when ``timeout_s`` runs out (empty: all up)."""
    deadline = time.monotonic() + timeout_s
    missing = list(names)
    while missing and time.monotonic() < deadline:
        seen = {keys.service_of(str(r.ok.key_expr)) for r in s.liveliness().get(keys.alive(robot), timeout=1.0) if r.ok}
        missing = [n for n in names if n not in seen]
        if missing:
            time.sleep(0.1)
    return missing


def call(s: zenoh.Session, key_expr: str, payload: bytes = b"", timeout_s: float = DEFAULT_TIMEOUT_S) -> bytes:
    """One request, one answer; RemoteError for an error reply, NoReply when nobody answers in time."""
    return call_full(s, key_expr, payload, timeout_s).payload


def call_full(
    s: zenoh.Session,
    key_expr: str,
    payload: bytes = b"",
    timeout_s: float = DEFAULT_TIMEOUT_S,
    cancel: zenoh.CancellationToken | None = None,
    sent: Callable[[], None] | None = None,
) -> Answer:
    """As ``call``, keeping the reply's raw bytes. ``cancel`` abandons the wait (a driver seen to die);
    ``sent`` is called once the query is out, before the wait."""
    kw: dict[str, Any] = {"cancellation_token": cancel} if cancel is not None else {}
    t0 = time.monotonic()
    trace("ask", key_expr)
    try:
        replies = s.get(key_expr, payload=payload, timeout=timeout_s, **kw)
    except zenoh.ZError:
        # A token cancelled before the query went out makes ``get`` raise instead of
        # returning an empty stream: the same case as a driver that died mid-answer.
        if cancel is not None and cancel.is_cancelled:
            raise NoReply(f"{key_expr}: cancelled (its service was lost)") from None
        raise
    if sent is not None:
        sent()
    for reply in replies:
        trace("answered", key_expr)
        if reply.ok is not None:
            att = reply.ok.attachment
            if att is not None:  # arrays: the JSON rides as the attachment, the bytes as the payload
                return Answer(att.to_bytes(), reply.ok.payload.to_bytes())
            return Answer(reply.ok.payload.to_bytes())
        err = reply.err.payload.to_bytes()
        try:
            e = json.loads(err)["error"]
            raise RemoteError(e.get("code", "error"), e.get("message", ""), e.get("field"))
        except (json.JSONDecodeError, KeyError, TypeError):
            raise RemoteError("error", err.decode(errors="replace")) from None
    if time.monotonic() - t0 < 0.9 * timeout_s:  # Zenoh knew of no queryable and ended the query at once
        raise NoReply(f"{key_expr}: no service answers it (is it running?)")
    raise NoReply(f"{key_expr}: no reply within {timeout_s} s (is the service running?)")


def call_model(
    s: zenoh.Session,
    key_expr: str,
    req: BaseModel | None,
    reply_type: type[Any],
    timeout_s: float = DEFAULT_TIMEOUT_S,
    cancel: zenoh.CancellationToken | None = None,
) -> Any:
    out = call_full(s, key_expr, req.model_dump_json().encode() if req is not None else b"{}", timeout_s, cancel)
    return reply_type.model_validate_json(out.payload)
