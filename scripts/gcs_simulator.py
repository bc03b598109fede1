"""A stand-in for a PI controller with a piezo stage (an E-727-like single axis): a TCP server speaking the subset of
PI's GCS 2.0 that `reflearn trial run --device pi-gcs:HOST:PORT` sends (trial/pi_gcs.py), with the bundled
PiezoStage FMU as its stage, never reset between runs of its wave generator.

    python scripts/gcs_simulator.py [--port 50000] [--servo-off] [--max-points 262144]

What it answers and refuses follows PI's GCS conventions (commands and queries one per line; a multi-line answer
ends each line but the last with a space before the linefeed; `ERR?` returns and clears the last error code):

    *IDN?  CSV?  SAI?  PUN?  TMN?  TMX?  SVO?  SVO  OVF?  POS?  MOV  ONT?
    SPA? <axis> 0x0E000200 (the servo update time)
    WCL  WAV <t> X|& PNT <first> <n> <v>...
    WSL  WGC  WTR  WGO  WGO?  #9 (generator running, a hex bit mask)  DRC  RTR  RTR?  TNR?  DRR? <first> <n> <t>...

and refuses, with the GCS error codes of pipython.gcserror: an unknown command (2), a wrong argument (1), a wave
point outside the travel range TMN..TMX (7, E7_PI_CNTR_POS_OUT_OF_LIMITS), a wave table or a record longer than
the controller holds (67 E67_PI_CNTR_WAVE_TOO_LARGE; 17 E17_PI_CNTR_PARAM_OUT_OF_RANGE for DRR?), a wave generator
started or a MOV with the servo off (5, E5_PI_CNTR_MOVE_WITHOUT_REF_OR_NO_SERVO), a table rate the stage cannot
play (17), reading more points than were recorded (77, E77_PI_CNTR_NOT_ENOUGH_RECORDED_DATA). Its axis is "1" in
um; the servo cycle 20 us (the stage's 10 kHz is a wave table and record rate divider of 5); two data recorder
tables (DRC options 1: the target position, 2: the position measured). `--drop-after N` closes the connection
after N commands (a link lost mid-trial), `--play-seconds S` makes a run of the wave generator last S,
`--trip-at-play N` trips the servo during the Nth, `--overflow-at-play N` overflows the control output during
the Nth (for the tests).
"""
from __future__ import annotations

import argparse
import socketserver
import threading
import time

import numpy as np

AXIS = "1"
SERVO_CYCLE = 20e-6             # [s]
MAX_POINTS = 262_144            # wave table points and record points (the E-727's data recorder length)
TRAVEL = (-10.0, 110.0)         # [um] TMN? / TMX? (the PiezoStage profile's stroke)
RECORDER_TABLES = 2
SERVO_TIME_PARAMETER = 0x0E000200       # SPA? parameter ID of the servo update time [s]
E_SYNTAX, E_UNKNOWN, E_NO_SERVO, E_LIMITS, E_RANGE, E_UNKNOWN_PARAMETER, E_WAVE_TOO_LARGE, E_NOT_RECORDED = \
    1, 2, 5, 7, 17, 54, 67, 77


class GcsError(Exception):
    def __init__(self, code: int):
        super().__init__(code)
        self.code = code


class Controller:
    """The controller's state and its stage: what the commands set, and the wave generator's run."""

    def __init__(self, servo: bool = True, max_points: int = MAX_POINTS, play_seconds: float = 0.0,
                 trip_at_play: int = 0, overflow_at_play: int = 0):
        from reflearn.fmi import build as fmubuild
        from reflearn.fmi.component import FmuComponent
        self.stage = FmuComponent(fmubuild.bundled_fmu("PiezoStage", 2), inputs=("x_r",), outputs=("x",),
                                  required=("x_r", "x"))
        self.servo, self.max_points, self.error = servo, max_points, 0
        self.play_seconds = play_seconds      # how long a run of the wave generator takes at least (a slow stage)
        self.plays = 0                        # runs of the wave generator
        self.trip_at_play = trip_at_play      # the servo trips during this run (0: never)
        self.overflow_at_play = overflow_at_play      # the control output overflows during this run (0: never)
        self.overflow = False
        self.tables: dict[int, list[float]] = {}
        self.connected: dict[int, int] = {}     # wave generator -> table
        self.cycles, self.rate, self.rec_rate = 1, 1, 1
        self.recorder: dict[int, int] = {1: 1, 2: 2}          # record table -> option (1 target, 2 position)
        self.recorded: dict[int, np.ndarray] = {}
        self.target = self.position = 0.0
        self.running = False
        self.lock = threading.Lock()

    def play(self) -> None:
        """WGO 1 1: the wave generator plays its table `cycles` times at its rate; the recorder records from its
        start, at its own rate, the target and the measured position."""
        if 1 not in self.connected or not self.tables.get(self.connected[1]):
            raise GcsError(E_SYNTAX)
        if not self.servo:
            raise GcsError(E_NO_SERVO)
        step = self.stage.step
        if abs(self.rate * SERVO_CYCLE - step) > 1e-12 or abs(self.rec_rate * SERVO_CYCLE - step) > 1e-12:
            raise GcsError(E_RANGE)            # this stage plays and records at its own 10 kHz only
        table = np.tile(np.asarray(self.tables[self.connected[1]], float), self.cycles)
        if len(table) > self.max_points:
            raise GcsError(E_WAVE_TOO_LARGE)
        mode = "continue" if self.stage.elapsed is not None else "start"
        out = self.stage.simulate({"x_r": table}, mode=mode)
        self.plays += 1
        time.sleep(self.play_seconds)
        if self.plays == self.trip_at_play:
            self.servo = False                # the stage tripped its servo: the run ends, SVO? says 0
        if self.plays == self.overflow_at_play:
            self.overflow = True              # OVF? says 1 until the controller is reset
        self.target, self.position = float(table[-1]), float(out["x"][-1])
        self.recorded = {k: table if opt == 1 else np.asarray(out["x"]) for k, opt in self.recorder.items()}

    def move(self, value: float) -> None:
        """MOV: the stage moved to `value` (held there for 20 ms)."""
        if not self.servo:
            raise GcsError(E_NO_SERVO)
        if not TRAVEL[0] <= value <= TRAVEL[1]:
            raise GcsError(E_LIMITS)
        mode = "continue" if self.stage.elapsed is not None else "start"
        out = self.stage.simulate({"x_r": np.full(200, value)}, mode=mode)
        self.target, self.position = value, float(out["x"][-1])


def _pairs(args: list[str]) -> list[tuple[str, str]]:
    if len(args) % 2:
        raise GcsError(E_SYNTAX)
    return list(zip(args[::2], args[1::2]))


def answer(ctl: Controller, line: str) -> str | None:
    """The controller's answer to one line (None for a command, which answers nothing); GcsError sets ERR?."""
    if line in ("\x09", "#9"):
        return f"{int(ctl.running):x}\n"
    words = line.split()
    cmd, args = words[0].upper(), words[1:]
    if cmd == "ERR?":
        code, ctl.error = ctl.error, 0
        return f"{code}\n"
    queries = {"*IDN?": lambda: "(c)2026 reflearn, GCS simulator (E-727-like), 0, 1.0\n", "CSV?": lambda: "2.0\n",
               "SAI?": lambda: f"{AXIS}\n", "PUN?": lambda: f"{AXIS}=um\n", "TMN?": lambda: f"{AXIS}={TRAVEL[0]}\n",
               "TMX?": lambda: f"{AXIS}={TRAVEL[1]}\n", "SVO?": lambda: f"{AXIS}={int(ctl.servo)}\n",
               "POS?": lambda: f"{AXIS}={ctl.position:.6f}\n", "ONT?": lambda: f"{AXIS}=1\n",
               "WGO?": lambda: f"1={int(ctl.running)}\n", "OVF?": lambda: f"{AXIS}={int(ctl.overflow)}\n",
               "RTR?": lambda: f"{ctl.rec_rate}\n", "TNR?": lambda: f"{RECORDER_TABLES}\n"}
    if cmd in queries:
        return queries[cmd]()
    if cmd == "DRR?":
        return _record(ctl, args)
    if cmd == "SPA?":           # the one parameter asked: the servo update time (E-727: 0x0E000200)
        if args[1:2] and int(args[1], 0) == SERVO_TIME_PARAMETER:
            return f"{args[0]} 0x{SERVO_TIME_PARAMETER:08X}={SERVO_CYCLE:.6e}\n"
        raise GcsError(E_UNKNOWN_PARAMETER)
    commands = {"SVO": _svo, "MOV": _mov, "WCL": _wcl, "WAV": _wav, "WSL": _wsl, "WGC": _wgc, "WTR": _wtr,
                "WGO": _wgo, "DRC": _drc, "RTR": _rtr}
    if cmd not in commands:
        raise GcsError(E_UNKNOWN)
    try:
        commands[cmd](ctl, args)
    except (ValueError, IndexError, KeyError):
        raise GcsError(E_SYNTAX) from None
    return None


def _svo(ctl, args):
    for axis, value in _pairs(args):
        ctl.servo = bool(int(value))


def _mov(ctl, args):
    for axis, value in _pairs(args):
        ctl.move(float(value))


def _wcl(ctl, args):
    for t in args:
        ctl.tables[int(t)] = []


def _wav(ctl, args):
    table, append, kind, first, n, values = int(args[0]), args[1], args[2].upper(), int(args[3]), int(args[4]), \
        [float(v) for v in args[5:]]
    if kind != "PNT" or append not in ("X", "&") or len(values) != n or first != 1:
        raise GcsError(E_SYNTAX)
    points = ([] if append == "X" else ctl.tables.get(table, [])) + values
    if len(points) > ctl.max_points:
        raise GcsError(E_WAVE_TOO_LARGE)
    if any(not TRAVEL[0] <= v <= TRAVEL[1] for v in values):
        raise GcsError(E_LIMITS)
    ctl.tables[table] = points


def _wsl(ctl, args):
    for gen, table in _pairs(args):
        ctl.connected[int(gen)] = int(table)


def _wgc(ctl, args):
    for gen, n in _pairs(args):
        if int(n) < 1:
            raise GcsError(E_RANGE)
        ctl.cycles = int(n)


def _wtr(ctl, args):
    rate, interpol = int(args[1]), int(args[2])
    if rate < 1 or interpol != 0:
        raise GcsError(E_RANGE)
    ctl.rate = rate


def _wgo(ctl, args):
    for gen, mode in _pairs(args):
        if int(mode) == 1:
            ctl.running = True
            try:
                ctl.play()
            finally:
                ctl.running = False


def _drc(ctl, args):
    table, source, option = int(args[0]), args[1], int(args[2])
    if not 1 <= table <= RECORDER_TABLES or source != AXIS or option not in (1, 2):
        raise GcsError(E_RANGE)
    ctl.recorder[table] = option


def _rtr(ctl, args):
    if int(args[0]) < 1:
        raise GcsError(E_RANGE)
    ctl.rec_rate = int(args[0])


def _record(ctl, args) -> str:
    """DRR? FIRST N TABLE...: a GCS array (header, then a row of values per point)."""
    try:
        first, n, tables = int(args[0]), int(args[1]), [int(t) for t in args[2:]]
    except (ValueError, IndexError):
        raise GcsError(E_SYNTAX) from None
    if first < 1 or n < 1 or n > ctl.max_points or not tables or any(t not in ctl.recorder for t in tables):
        raise GcsError(E_RANGE)
    if any(len(ctl.recorded.get(t, ())) < first - 1 + n for t in tables):
        raise GcsError(E_NOT_RECORDED)
    head = ["# REM E-727 simulator", "# VERSION = 1", "# TYPE = 1", "# SEPARATOR = 32", f"# DIM = {len(tables)}",
            f"# SAMPLE_TIME = {ctl.rec_rate * SERVO_CYCLE:.9g}", f"# NDATA = {n}"]
    head += [f"# NAME{i} = {'Target' if ctl.recorder[t] == 1 else 'Position'} of axis {AXIS}"
             for i, t in enumerate(tables)]
    rows = np.column_stack([ctl.recorded[t][first - 1:first - 1 + n] for t in tables])
    lines = head + ["# END_HEADER"] + [" ".join(f"{v:.9f}" for v in row) for row in rows]
    return " \n".join(lines) + "\n"


def _lines(sock):
    """What a client sends, line by line: a GCS single-character command (#9 is the byte 9, sent alone without a
    linefeed) as a line of its own."""
    buf = b""
    while True:
        while buf:
            if buf[0] < 0x20 and buf[:1] not in (b"\r", b"\n"):
                yield buf[:1].decode("ascii")
                buf = buf[1:]
                continue
            end = buf.find(b"\n")
            if end < 0:
                break
            yield buf[:end].decode("ascii", "replace").rstrip("\r")
            buf = buf[end + 1:]
        data = sock.recv(65536)
        if not data:
            return
        buf += data


class _Handler(socketserver.BaseRequestHandler):
    def handle(self):
        server = self.server
        for line in _lines(self.request):
            if not line.strip() and line != "\x09":
                continue
            if server.hook is not None:     # a test's look at each line (it may kill the client there)
                server.hook(line, server.controller)
            with server.controller.lock:
                server.commands += 1
                if server.drop_after and server.commands > server.drop_after:
                    return                  # the link is lost: the client sees the connection close
                try:
                    reply = answer(server.controller, line if line == "\x09" else line.strip())
                except GcsError as e:
                    server.controller.error, reply = e.code, None
                except Exception:           # noqa: BLE001 - a bad line is a syntax error, never the server's end
                    server.controller.error, reply = E_SYNTAX, None
            if reply is not None:
                self.request.sendall(reply.encode("ascii"))


class GcsSimulator(socketserver.ThreadingTCPServer):
    """The server on localhost:`port` (0: any free port; .port says which), with its Controller."""
    allow_reuse_address = True
    daemon_threads = True

    def __init__(self, port: int = 0, servo: bool = True, max_points: int = MAX_POINTS, drop_after: int = 0,
                 play_seconds: float = 0.0, trip_at_play: int = 0, overflow_at_play: int = 0):
        super().__init__(("127.0.0.1", port), _Handler)
        self.controller = Controller(servo, max_points, play_seconds, trip_at_play, overflow_at_play)
        self.commands, self.drop_after = 0, drop_after
        self.hook = None        # hook(line, controller): called before each line is answered
        self.port = self.server_address[1]

    def start(self) -> "GcsSimulator":
        threading.Thread(target=self.serve_forever, daemon=True).start()
        return self

    def stop(self) -> None:
        """No more connections: a client that connects now is refused, as by a controller switched off."""
        self.shutdown()
        self.server_close()


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--port", type=int, default=50000, help="TCP port on localhost (PI's default: 50000)")
    p.add_argument("--servo-off", action="store_true", help="start with the servo off (the wave generator refuses)")
    p.add_argument("--max-points", type=int, default=MAX_POINTS, help="wave table and record points it holds")
    p.add_argument("--drop-after", type=int, default=0, help="close the connection after this many commands")
    p.add_argument("--play-seconds", type=float, default=0.0, help="a run of the wave generator takes this long")
    p.add_argument("--trip-at-play", type=int, default=0, help="the servo trips during this run of the generator")
    p.add_argument("--overflow-at-play", type=int, default=0, help="the control output overflows during this run")
    a = p.parse_args(argv)
    server = GcsSimulator(a.port, not a.servo_off, a.max_points, a.drop_after, a.play_seconds, a.trip_at_play,
                          a.overflow_at_play)
    print(f"GCS simulator on localhost:{server.port} (Ctrl-C ends it)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
