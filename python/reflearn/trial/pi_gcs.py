"""The `pi-gcs:HOST[:PORT]` device of `reflearn trial run`: a Physik Instrumente controller (E-727, E-712, E-709)
driven over TCP/IP with PI's own client, pipython (an optional extra, `pip install 'reflearn[pi]'`; PI's
proprietary licence, docs/real-stage.md), imported only here.

Per trial, the sequence of PI's pipython samples (wavegenerator.py: WCL, WAV_PNT in bunches, WSL, WGC, WTR, MOV
to the first point and wait on target, WGO, poll the generator, WGO 0; datarecorder.py: DRC, RTR, qDRR and its
buffer), as PI's GCS 2.0 commands manual describes them in its wave generator and data recorder sections:

    connect      (pipython's own CSV? and *IDN?), SAI? (the first axis), PUN? (its unit), TMN?/TMX? (its travel
                 range), SPA? axis 0x0E000200 (the servo update time: the wave table and record rate dividers are
                 the table's sample time over it)
    each trial   SVO?, OVF? (closed loop, no overflow, or refused), the table checked against TMN..TMX and
                 [trial.limits] and the record length against MAX_RECORD, then WCL 1, WAV 1 X|& PNT ... (BUNCH
                 points a line), WSL 1 1, WGC 1 cycles, WTR 1 divider 0, DRC 1 axis 1 (target), DRC 2 axis 2
                 (position), RTR divider, MOV axis first, ONT? until on target, WGO 1 1, #9 until the generator
                 stops, WGO 1 0, DRR? 1 N 1 2, SVO? and OVF? again, MOV axis first (the stage left at rest at the
                 table's first value)

and writes the recording as [trial.recording] names its columns (time, x the position, x_r the target, in
their units; the controller records no voltage here, so a recording spec naming u is refused). A GCS error, a
servo found off or a lost connection is a TrialError of one line: nothing is learnt from that trial, and the
next `trial run` plays it again.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .recording import write_recording
from .state import TrialError

DEFAULT_PORT = 50000            # PI's TCP port
SERVO_TIME_PARAMETER = 0x0E000200
BUNCH = 100                     # wave points per WAV line (pipython's sample: 10; short lines for any controller)
MAX_RECORD = 262_144            # data recorder points a trial may ask for (the E-727's record length)
UNITS = {"um": 1.0, "µm": 1.0, "mm": 1e3, "nm": 1e-3, "m": 1e6}
POLL = 0.005                    # [s] between #9 queries
TIMEOUT = -7                    # pipython's GCS error of an answer that did not come (E_7_COM_TIMEOUT)


@dataclass
class PiGcsDevice:
    """pi-gcs:HOST[:PORT] (the module's docstring): prepare() connects and reads the axis, play() plays one trial."""
    host: str
    port: int = DEFAULT_PORT
    dev: object = field(default=None, repr=False)
    axis: str = ""
    um_per_unit: float = 1.0
    travel: tuple = ()
    divider: int = 1
    resolved: object = field(default=None, repr=False)
    sent: list | None = None        # a dry run's GCS lines (None: the commands are sent)

    @classmethod
    def parse(cls, spec: str) -> "PiGcsDevice":
        host, _, port = spec.partition(":")[2].partition(":")
        if not host or (port and not port.isdigit()):
            raise TrialError(f"--device {spec!r}: expected pi-gcs:HOST or pi-gcs:HOST:PORT")
        return cls(host, int(port) if port else DEFAULT_PORT)

    @property
    def name(self) -> str:
        return f"--device pi-gcs:{self.host}:{self.port}"

    def prepare(self, resolved, root: Path) -> None:
        trial = resolved.trial
        if resolved.axes.multi:
            raise TrialError(f"{self.name}: drives one axis; a scan's axes are not built for it yet")
        if trial.table_unit == "V":
            raise TrialError(f"{self.name}: plays position tables; trial.table_unit is 'V'")
        extra = [sig for sig in trial.recording.columns if sig not in ("time", "x", "x_r")]
        if extra:
            raise TrialError(f"{self.name}: records the target and the position; trial.recording names "
                             f"{', '.join(extra)}, which it does not record")
        self.resolved = resolved
        self._connect()
        self.axis = str(self._gcs(lambda d: d.axes[0], "SAI?"))
        unit = str(self._gcs(lambda d: d.qPUN(self.axis)[self.axis], "PUN?")).strip()
        if unit.lower() not in UNITS:
            raise TrialError(f"{self.name}: axis {self.axis}'s unit is {unit!r}, expected one of {', '.join(UNITS)}")
        self.um_per_unit = UNITS[unit.lower()]
        self.travel = tuple(self.um_per_unit * float(self._gcs(q, n)[self.axis])
                            for q, n in ((lambda d: d.qTMN(self.axis), "TMN?"), (lambda d: d.qTMX(self.axis), "TMX?")))
        # the raw query: pipython's qSPA also asks HPA? for the parameter's type, which not every controller answers
        query = f"SPA? {self.axis} 0x{SERVO_TIME_PARAMETER:08X}"
        reply = str(self._gcs(lambda d: d.ReadGCSCommand(query), query))
        try:
            servo = float(reply.split("=")[-1])
        except ValueError:
            raise TrialError(f"{self.name}: {query} answered {reply.strip()!r}, not the servo update time") from None
        self.divider = int(round(trial.sample_time / servo))
        if self.divider < 1 or abs(self.divider * servo - trial.sample_time) > 1e-9 * trial.sample_time:
            raise TrialError(f"{self.name}: trial.sample_time {trial.sample_time:g} s is not a whole number of the "
                             f"controller's {servo:g} s servo cycles")
        low, high = trial.limits.stroke
        if low < self.travel[0] or high > self.travel[1]:
            raise TrialError(f"{self.name}: trial.limits.stroke [{low:g}, {high:g}] um reaches outside axis "
                             f"{self.axis}'s travel range {self.travel[0]:g} to {self.travel[1]:g} um (TMN?, TMX?)")

    def _connect(self) -> None:
        try:
            from pipython import GCSDevice
            from pipython.pidevice.interfaces.pisocket import PISocket
        except ImportError:
            raise TrialError(f"{self.name}: needs PI's pipython: pip install 'reflearn[pi]' (PI's licence: "
                             "docs/real-stage.md)") from None

        class _Socket(PISocket):
            # pipython's gateways share one class-level list of connection callbacks: a device closed before
            # was called back when the next one connected, on its closed socket; this connection's own list
            _connection_status_changed_callbacks = []

            def close(self):            # pipython closes its socket again when the device is collected
                if self.connected:
                    super().close()
        try:
            self.dev = GCSDevice(gateway=_Socket(host=self.host, port=self.port))
        except OSError as e:
            raise TrialError(f"{self.name}: cannot connect ({e.strerror or e})") from None

    def close(self) -> None:
        """Close the connection (once: pipython would close it again when the device is collected)."""
        if self.dev is not None:
            dev, self.dev = self.dev, None
            try:
                dev.__exit__(None, None, None)      # pipython's own close: its callback removed, the socket closed
            except OSError:             # a link already lost
                pass

    def _gcs(self, call, what: str, trial: int | None = None):
        """call(device), a GCSError or a lost link raised as one TrialError line naming `what` was sent."""
        from pipython import GCSError
        when = f" in trial {trial}" if trial else ""
        try:
            return call(self.dev)
        except GCSError as e:
            if e.val == TIMEOUT:
                raise TrialError(f"{self.name}: {what}{when}: no answer within {self.dev.timeout / 1000:g} s (the "
                                 "connection was lost, or the controller hangs); nothing was learnt from it") from None
            raise TrialError(f"{self.name}: {what}{when}: GCS error {e.val}: {' '.join(str(e).split())}; nothing "
                             "was learnt from it") from None
        except (OSError, EOFError) as e:
            raise TrialError(f"{self.name}: {what}{when}: the connection was lost ({e.strerror or e}); nothing "
                             "was learnt from it") from None

    def _check_servo(self, trial: int, when: str) -> None:
        """The axis in closed loop and its control output within range (SVO?, OVF?), or a TrialError."""
        if self.sent is not None:
            self.sent.append(f"SVO? {self.axis}, OVF? {self.axis}  (asked in a dry run too)")
        if not self._gcs(lambda d: d.qSVO(self.axis)[self.axis], "SVO?", trial):
            raise TrialError(f"{self.name}: the servo of axis {self.axis} is off {when} trial {trial} (the stage "
                             "tripped it, or it was never on): switch it on (SVO) and run again; nothing was "
                             "learnt from it")
        if self._gcs(lambda d: d.qOVF(self.axis)[self.axis], "OVF?", trial):
            raise TrialError(f"{self.name}: axis {self.axis}'s control output is in overflow {when} trial {trial} "
                             "(OVF?: the reference asks more than the amplifier gives): clear it and run again; "
                             "nothing was learnt from it")

    def play(self, tables_: dict[str, Path], recording: Path, trial: int, method: str, cycles: int = 1) -> None:
        """Play one trial's table `cycles` times with the recorder armed and write the recording to `recording`."""
        points = self._checked(tables_, cycles)
        x_r, x = self._run(points, cycles, trial)
        spec = self.resolved.trial
        write_recording(recording, spec.recording, {"time": np.arange(len(points) * cycles) * spec.sample_time,
                                                    "x_r": np.asarray(x_r) * self.um_per_unit,
                                                    "x": np.asarray(x) * self.um_per_unit})

    def dry(self, tables_: dict[str, Path], trial: int, method: str, cycles: int = 1) -> list[str]:
        """The GCS lines play() would send for this trial (the queries it would ask, too), sending only those."""
        points = self._checked(tables_, cycles)
        self.sent = []
        self._run(points, cycles, trial)
        return self.sent

    def _checked(self, tables_: dict[str, Path], cycles: int) -> np.ndarray:
        """The table's points in the axis's unit, refused (TrialError naming the line) where a point lies outside
        [trial.limits] or the travel range, or the record would be longer than the recorder holds."""
        from .tables import um_per_unit
        spec = self.resolved.trial
        path = next(iter(tables_.values()))
        um = np.loadtxt(path, ndmin=1) * um_per_unit(spec)
        low, high = spec.limits.stroke
        bad = np.flatnonzero((um < max(low, self.travel[0])) | (um > min(high, self.travel[1])))
        if len(bad):
            raise TrialError(f"{path}: line {bad[0] + 1}: {um[bad[0]]:g} um is outside trial.limits.stroke and "
                             f"axis {self.axis}'s travel range; not sent")
        n = len(um) * cycles
        if n > MAX_RECORD:
            raise TrialError(f"{path}: {cycles} x {len(um)} = {n} points to record, more than the {MAX_RECORD} the "
                             "controller's data recorder holds")
        return um / self.um_per_unit

    def _send(self, text: str, call, trial: int):
        """One command to the controller (`text`, the GCS line, as a dry run lists it instead of sending it)."""
        if self.sent is not None:
            self.sent.append(text)
            return None
        return self._gcs(call, text.split()[0], trial)

    def _run(self, points: np.ndarray, cycles: int, trial: int) -> tuple[list, list]:
        """The trial on the controller (the module's sequence); (target, position) as recorded."""
        ax, k, n = self.axis, trial, len(points) * cycles
        self._check_servo(k, "before")
        self._send("WCL 1", lambda d: d.WCL(1), k)
        for i in range(0, len(points), BUNCH):
            part = [float(v) for v in points[i:i + BUNCH]]
            flag = "X" if i == 0 else "&"
            self._send(f"WAV 1 {flag} PNT 1 {len(part)} {part[0]:.6g} ... {part[-1]:.6g}",
                       lambda d: d.WAV_PNT(1, 1, len(part), flag, part), k)
        first = float(points[0])
        for text, call in (("WSL 1 1", lambda d: d.WSL(1, 1)), (f"WGC 1 {cycles}", lambda d: d.WGC(1, cycles)),
                           (f"WTR 1 {self.divider} 0", lambda d: d.WTR(1, self.divider, 0)),
                           (f"DRC 1 {ax} 1 2 {ax} 2", lambda d: d.DRC([1, 2], [ax, ax], [1, 2])),
                           (f"RTR {self.divider}", lambda d: d.RTR(self.divider)),
                           (f"MOV {ax} {first:.6g}", lambda d: d.MOV(ax, first))):
            self._send(text, call, k)
        if self.sent is not None:
            self.sent += [f"ONT? {ax} (polled until on target)", "WGO 1 1",
                          "chr(9): generators running? (polled until they stop)", "WGO 1 0", f"DRR? 1 {n} 1 2",
                          f"SVO? {ax}, OVF? {ax}", f"MOV {ax} {first:.6g}"]
            return [], []
        while not self._gcs(lambda d: d.qONT(ax)[ax], "ONT?", k):
            time.sleep(POLL)
        self._gcs(lambda d: d.WGO(1, 1), "WGO", k)
        while any(self._gcs(lambda d: d.IsGeneratorRunning([1]), "#9", k).values()):
            time.sleep(POLL)
        self._gcs(lambda d: d.WGO(1, 0), "WGO", k)
        self._gcs(lambda d: d.qDRR([1, 2], 1, n), "DRR?", k)
        while self._gcs(lambda d: d.bufstate, "DRR?", k) is not True:
            time.sleep(POLL)
        target, position = self._gcs(lambda d: d.bufdata, "DRR?", k)
        if len(target) < n:
            raise TrialError(f"{self.name}: DRR? in trial {k}: {len(target)} points recorded, {n} asked for; "
                             "nothing was learnt from it")
        self._check_servo(k, "after")
        self._gcs(lambda d: d.MOV(ax, first), "MOV", k)       # left at rest at the table's first value
        return target, position
