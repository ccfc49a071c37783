"""On-board logs of the loopback vehicle: one ULog per armed period, served by LOG_REQUEST_* and MAVLink FTP.

PX4 logs from arming to disarming (SDLOG_MODE 0) into /fs/microsd/log/<date>/<time>.ulg and serves the files
with the log protocol (LOG_REQUEST_LIST -> LOG_ENTRY, LOG_REQUEST_DATA -> LOG_DATA, 90 bytes each;
mavlink.io/en/services/log.html) and MAVLink FTP (mavlink.io/en/services/ftp.html). Here the ULog of an
armed period is the simulator's trace over that period written by px4mix.sim's recorder (the same writer as
``serve --record``), in a background thread so the control loop does not stall; a log is listed once written.
SDLOG_PROFILE picks the topic rates as on PX4: the default set (1) caps every topic at 50 Hz; set the high-rate
(16) or system-identification (8) bit for the 250 Hz logs mixer fitting wants.
FTP is read-only: list, open, read, burst read, CRC32, sessions; writes are refused (FileProtected).
"""

from __future__ import annotations

import collections
import functools
import logging
import struct
import threading
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

log = logging.getLogger(__name__)

LOG_DATA_LEN = 90
LOG_DATA_PER_TICK = 8  # LOG_DATA messages sent per tick (250 Hz: 180 kB/s of log per simulated second)
FTP_BURST_PER_TICK = 8  # FTP burst packets per tick (480 kB/s per simulated s)
FTP_DATA_LEN = 239
FTP_MAX_SESSIONS = 4
LOG_ROOT = "/fs/microsd/log"


class FtpOp:
    NONE, TERMINATE, RESET, LIST, OPEN_RO, READ, CREATE, WRITE, REMOVE_FILE, MKDIR, RMDIR, OPEN_WO, TRUNCATE, \
        RENAME, CRC32, BURST_READ = range(16)
    ACK, NAK = 128, 129


class FtpErr:
    FAIL, FAIL_ERRNO, INVALID_DATA_SIZE, INVALID_SESSION, NO_SESSIONS, EOF, UNKNOWN_COMMAND, FILE_EXISTS, \
        FILE_PROTECTED, FILE_NOT_FOUND = range(1, 11)


def px4_crc32(data: bytes) -> int:
    """PX4's crc32part(data, len, 0): the reflected IEEE table without zlib's pre- and post-inversion."""
    return (zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF) & 0xFFFFFFFF


@dataclass
class LogEntry:
    id: int
    path: Path
    time_utc: int
    size: int

    @property
    def ftp_path(self) -> str:
        t = time.gmtime(self.time_utc)
        return f"{LOG_ROOT}/{time.strftime('%Y-%m-%d', t)}/{time.strftime('%H_%M_%S', t)}_{self.id}.ulg"


def _ftp_payload(seq: int, session: int, opcode: int, req_opcode: int, offset: int = 0, data: bytes = b"",
                 burst_complete: int = 0) -> list[int]:
    head = struct.pack("<HBBBBBBI", seq & 0xFFFF, session, opcode, len(data), req_opcode, burst_complete, 0, offset)
    return list(head + data + bytes(251 - len(head) - len(data)))


class LogStore:
    """Writes and serves the armed-period ULogs of one vehicle. ``keep_trace``: leave the backend's trace whole
    (``serve --record`` writes the whole session too); otherwise it is cleared at every arming."""

    def __init__(self, directory, keep_trace: bool = False):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.keep_trace = keep_trace
        self.entries: list[LogEntry] = []
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._armed = False
        self._start_index = 0
        self._start_wall = 0
        self._queues: dict = {}  # (link id, peer) -> deque of messages to send
        self._sessions: dict[int, bytes] = {}
        self._bytes: dict[int, tuple] = {}  # log id -> (path, content) of finished logs
        self.errors: list[str] = []

    # --- recording -----------------------------------------------------------------------------------------

    def update(self, vehicle, t_s: float) -> None:
        if vehicle.commander.armed and not self._armed:
            self._armed = True
            backend = vehicle.backend
            if hasattr(backend, "clear_trace") and not self.keep_trace:
                backend.clear_trace()
            self._start_index = getattr(backend, "trace_length", 0)
            self._start_wall = int(time.time())
        self._pump(vehicle)

    def close_period(self, vehicle, t_s: float) -> None:
        if not self._armed:
            return
        self._armed = False
        backend = vehicle.backend
        if not hasattr(backend, "trace_arrays") or not getattr(backend, "record", False):
            return
        arrays = {k: v[self._start_index:] for k, v in backend.trace_arrays().items()}
        if len(arrays.get("t_s", ())) < 2:
            return
        log_id = len(self.entries) + len(self._threads)
        path = self.directory / f"log_{log_id:03d}.ulg"
        from px4mix.mavlink.server import log_rates_for_profile

        rates = log_rates_for_profile(vehicle.params.get("SDLOG_PROFILE", 1))
        th = threading.Thread(target=self._write, args=(path, backend, arrays, rates, log_id, self._start_wall),
                              daemon=True, name=f"ulog-{log_id}")
        self._threads.append(th)
        th.start()

    def _write(self, path, backend, arrays, rates, log_id, wall) -> None:
        from px4mix.mavlink.server import write_session_ulog

        try:
            write_session_ulog(path, backend, trace=arrays, log_rates_hz=rates)
            entry = LogEntry(log_id, path, wall, path.stat().st_size)
            with self._lock:
                self.entries.append(entry)
                self.entries.sort(key=lambda e: e.id)
            log.info("armed-period log %d: %s (%d bytes)", log_id, path, entry.size)
        except Exception as e:  # a failed log must not stop the vehicle; it is reported and not listed
            self.errors.append(f"{path}: {e}")
            log.warning("writing %s failed: %s", path, e)

    def wait(self, timeout_s: float = 30.0) -> None:
        """Wait for the logs being written (shutdown, tests)."""
        for th in self._threads:
            th.join(timeout_s)
        self._threads = [th for th in self._threads if th.is_alive()]

    def _content(self, e: LogEntry) -> bytes:
        """A log's bytes, read once (a finished log never changes; a download asks for many ranges of it)."""
        cached = self._bytes.get(e.id)
        if cached is None or cached[0] != e.path:
            while len(self._bytes) >= 2:  # the two most recently read logs only (a long session makes many)
                self._bytes.pop(next(iter(self._bytes)))
            cached = self._bytes[e.id] = (e.path, e.path.read_bytes())
        return cached[1]

    def entry(self, log_id: int) -> LogEntry | None:
        with self._lock:
            return next((e for e in self.entries if e.id == log_id), None)

    # --- MAVLink ---------------------------------------------------------------------------------------------

    def handlers(self, vehicle) -> dict:
        return {
            "LOG_REQUEST_LIST": lambda ls, peer, m: self._on_list(vehicle, ls, peer, m),
            "LOG_REQUEST_DATA": lambda ls, peer, m: self._on_data(vehicle, ls, peer, m),
            "LOG_REQUEST_END": lambda ls, peer, m: self._queues.pop((id(ls), peer, "log"), None),
            "LOG_ERASE": lambda ls, peer, m: self._on_erase(),
            "FILE_TRANSFER_PROTOCOL": lambda ls, peer, m: self._on_ftp(vehicle, ls, peer, m),
        }

    def _queue(self, ls, peer, kind: str = "log") -> collections.deque:
        return self._queues.setdefault((id(ls), peer, kind), collections.deque())

    def _pump(self, vehicle) -> None:
        for key, q in list(self._queues.items()):
            ls, peer = None, key[1]
            budget = LOG_DATA_PER_TICK if key[2] == "log" else FTP_BURST_PER_TICK
            while q and budget > 0:
                ls, item = q.popleft()
                msg = item() if callable(item) else item
                if msg is not None:
                    vehicle._send(ls, msg, peer)
                budget -= 1
            if not q:
                del self._queues[key]

    def _on_list(self, vehicle, ls, peer, m) -> None:
        with self._lock:
            entries = list(self.entries)
        q = self._queue(ls, peer)
        n = len(entries)
        if n == 0:
            q.append((ls, mav.MAVLink_log_entry_message(0, 0, 0, 0, 0)))
            return
        end = min(int(m.end), n - 1)
        for e in entries[int(m.start):end + 1]:
            q.append((ls, mav.MAVLink_log_entry_message(e.id, n, entries[-1].id, e.time_utc, e.size)))

    def _on_data(self, vehicle, ls, peer, m) -> None:
        e = self.entry(int(m.id))
        q = self._queue(ls, peer)
        if e is None or int(m.ofs) + int(m.count) >= e.size:
            q.clear()  # a request to the end of the file supersedes what is queued; gap requests queue up
        if e is None:
            q.append((ls, mav.MAVLink_log_data_message(int(m.id) & 0xFFFF, int(m.ofs), 0, [0] * LOG_DATA_LEN)))
            return
        data = self._content(e)
        start, stop = int(m.ofs), min(len(data), int(m.ofs) + int(m.count))
        if start >= stop:
            q.append((ls, mav.MAVLink_log_data_message(e.id, start, 0, [0] * LOG_DATA_LEN)))
            return

        def chunk_message(ofs: int, log_id: int = e.id):
            chunk = data[ofs:min(stop, ofs + LOG_DATA_LEN)]
            return mav.MAVLink_log_data_message(log_id, ofs, len(chunk), list(chunk) + [0] * (LOG_DATA_LEN - len(chunk)))

        # built when sent (LOG_DATA_PER_TICK a tick), not all at the request: a 3 MB log is 33,000 messages
        q.extend((ls, functools.partial(chunk_message, ofs)) for ofs in range(start, stop, LOG_DATA_LEN))

    def _on_erase(self) -> None:
        with self._lock:
            for e in self.entries:
                e.path.unlink(missing_ok=True)
            self.entries.clear()
            self._bytes.clear()

    # --- FTP ---------------------------------------------------------------------------------------------

    def _tree(self) -> dict[str, dict]:
        """Directory path -> {name: size or None for a directory}."""
        tree: dict[str, dict] = {"/": {"fs": None}, "/fs": {"microsd": None}, "/fs/microsd": {"log": None},
                                 LOG_ROOT: {}}
        with self._lock:
            entries = list(self.entries)
        for e in entries:
            d, name = e.ftp_path.rsplit("/", 1)
            tree[LOG_ROOT][d.rsplit("/", 1)[1]] = None
            tree.setdefault(d, {})[name] = e.size
        return tree

    def _file(self, path: str) -> LogEntry | None:
        with self._lock:
            return next((e for e in self.entries if e.ftp_path == path), None)

    def _on_ftp(self, vehicle, ls, peer, m) -> None:
        raw = bytes(m.payload)
        seq, session, op, size, _req, _burst, _pad, offset = struct.unpack("<HBBBBBBI", raw[:12])
        data = raw[12:12 + min(size, FTP_DATA_LEN)]
        arg = data.split(b"\0", 1)[0].decode("utf-8", "replace")
        path = "/" + arg.strip("/") if arg.strip("/") else "/"

        def reply(payload: list[int]):
            vehicle._send(ls, mav.MAVLink_file_transfer_protocol_message(0, m.get_srcSystem(), m.get_srcComponent(),
                                                                         payload), peer)

        def ack(body: bytes = b"", ofs: int = offset, sess: int = session, burst: int = 0):
            reply(_ftp_payload(seq + 1, sess, FtpOp.ACK, op, ofs, body, burst))

        def nak(code: int):
            reply(_ftp_payload(seq + 1, session, FtpOp.NAK, op, offset, bytes([code])))

        if op == FtpOp.NONE:
            return
        if op == FtpOp.TERMINATE:
            self._queues.pop((id(ls), peer, "ftp"), None)
            if self._sessions.pop(session, None) is None:
                return nak(FtpErr.INVALID_SESSION)
            return ack()
        if op == FtpOp.RESET:
            self._sessions.clear()
            return ack()
        if op == FtpOp.LIST:
            tree = self._tree()
            if path not in tree:
                return nak(FtpErr.FILE_NOT_FOUND)
            names = sorted(tree[path].items())
            if offset >= len(names):
                return nak(FtpErr.EOF)
            body = b""
            for name, sz in names[offset:]:
                rec = (f"D{name}" if sz is None else f"F{name}\t{sz}").encode() + b"\0"
                if len(body) + len(rec) > FTP_DATA_LEN:
                    break
                body += rec
            return ack(body)
        if op in (FtpOp.OPEN_RO, FtpOp.CRC32):
            e = self._file(path)
            if e is None:
                return nak(FtpErr.FILE_NOT_FOUND)
            content = self._content(e)
            if op == FtpOp.CRC32:
                return ack(struct.pack("<I", px4_crc32(content)))
            if len(self._sessions) >= FTP_MAX_SESSIONS:
                return nak(FtpErr.NO_SESSIONS)
            sid = next(i for i in range(FTP_MAX_SESSIONS) if i not in self._sessions)
            self._sessions[sid] = content
            return ack(struct.pack("<I", len(content)), ofs=0, sess=sid)
        if op in (FtpOp.READ, FtpOp.BURST_READ):
            content = self._sessions.get(session)
            if content is None:
                return nak(FtpErr.INVALID_SESSION)
            if offset >= len(content):
                return nak(FtpErr.EOF)
            n = min(FTP_DATA_LEN, size or FTP_DATA_LEN)
            if op == FtpOp.READ:
                return ack(content[offset:offset + n])
            q = self._queue(ls, peer, "ftp")
            q.clear()  # a new burst (e.g. from a gap the client saw) replaces the one still being sent
            for i, ofs in enumerate(range(offset, len(content), n)):
                last = ofs + n >= len(content)
                q.append((ls, mav.MAVLink_file_transfer_protocol_message(
                    0, m.get_srcSystem(), m.get_srcComponent(),
                    _ftp_payload(seq + 1 + i, session, FtpOp.ACK, op, ofs, content[ofs:ofs + n], int(last)))))
            return
        if op in (FtpOp.CREATE, FtpOp.WRITE, FtpOp.REMOVE_FILE, FtpOp.MKDIR, FtpOp.RMDIR, FtpOp.OPEN_WO,
                  FtpOp.TRUNCATE, FtpOp.RENAME):
            return nak(FtpErr.FILE_PROTECTED)
        return nak(FtpErr.UNKNOWN_COMMAND)
