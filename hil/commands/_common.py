"""Arguments and helpers shared by several `hil` subcommands (log, live view, wire timing,
strict lockstep, SecOC key, --config tables, the classic-profile pitch warning).

A module of its own so that the command modules never import one another."""

from __future__ import annotations

import sys
import tomllib

from hil.errors import UserError

CONTROLLERS = ("sesc-kf", "sesc-oracle", "sesc-flat", "none")


# --- recording (hil/recording): --log, --no-log, --log-rollover ---
def add_log_args(p) -> None:
    g = p.add_argument_group("logging (MCAP, see docs/logging.md)")
    g.add_argument(
        "--log",
        metavar="PATH",
        help="write the MCAP log here (default logs/<command>-<time>-<pid>.mcap)",
    )
    g.add_argument("--no-log", action="store_true", help="do not write a log")
    g.add_argument(
        "--log-rollover",
        type=float,
        default=10.0,
        metavar="MIN",
        help="start a new log file every MIN minutes of simulated time (default 10; 0: never)",
    )
    g.add_argument(
        "--live",
        metavar="[HOST:]PORT",
        help="serve the log's channels live over the Foxglove WebSocket protocol (Foxglove, "
        "Lichtblick: open connection > Foxglove WebSocket, ws://127.0.0.1:PORT; the host "
        "defaults to 127.0.0.1, port 0 = any free one); works with --no-log too",
    )


def live_from_args(args) -> tuple[str, int] | None:
    """(host, port) of --live, checked; None if not given."""
    spec = getattr(args, "live", None)
    if spec is None:
        return None
    from hil.recording.live import parse_live

    return parse_live(spec)


def notify(msg: str) -> None:
    """A session's one-line message for the user (stderr, so --json output stays clean)."""
    print(msg, file=sys.stderr, flush=True)


def print_live(url: str | None) -> None:
    if url:
        print(f"live view: {url} (Foxglove/Lichtblick: open connection > Foxglove WebSocket; "
              "layout docs/foxglove-layout.json)", file=sys.stderr, flush=True)  # fmt: skip


def add_strict_lockstep_arg(p) -> None:
    """--strict-lockstep (hil run, soak, compare, identify): one definition, one help text."""
    p.add_argument(
        "--strict-lockstep",
        action="store_true",
        help="zero-delay lockstep: the robot waits for the answer to SYNC(k) and applies it "
        "before stepping (the nodes take turns; about half as fast; lockstep only; default: "
        "the command acts one cycle later, as on a bus)",
    )


def add_deadline_arg(p) -> None:
    """--deadline-us (hil run, soak, emulate): lockstep that drops late answers as real time."""
    p.add_argument(
        "--deadline-us",
        type=float,
        metavar="US",
        help="lockstep: drop as late (a deadline miss) every command that reaches the bus more "
        "than US microseconds after its SYNC, as real time would (1000 on fd, 2000 on "
        "classic: the period); every lockstep summary reports the answers' latency and warns "
        "when real time would miss",
    )


def add_wire_args(p) -> None:
    """--wire-timing, --wire-data-bitrate, --wire-latency-us (hil run / hil soak)."""
    g = p.add_argument_group(
        "bus timing (docs/protocol.md: a command answering SYNC(k) acts at tick k+1, in real "
        "time and in lockstep alike)"
    )
    g.add_argument(
        "--wire-timing",
        action="store_true",
        help="lockstep: model each frame's time on the wire (ID arbitration, the DBC's "
        "bitrates): a command that ends on the wire after its deadline (SYNC(k+1)) is dropped "
        "and counted",
    )
    add_strict_lockstep_arg(g)
    add_deadline_arg(g)
    g.add_argument(
        "--pipeline",
        action="store_true",
        help="the default timing (the robot steps while the controller computes); kept for old "
        "scripts",
    )
    g.add_argument(
        "--wire-data-bitrate",
        type=float,
        metavar="BPS",
        help="FD data-phase bitrate of the wire model (default: the DBC's; implies --wire-timing)",
    )
    g.add_argument(
        "--wire-latency-us",
        type=float,
        metavar="US",
        help="controller compute time between its last sensor frame and its commands "
        "(default 200; implies --wire-timing)",
    )


def wire_from_args(args) -> dict | None:
    """The RunConfig.wire_timing of --wire-*, checked in the flags' own units; None if off."""
    from hil.session import check_wire_timing

    wire: dict = {}
    rate, lat_us = getattr(args, "wire_data_bitrate", None), getattr(args, "wire_latency_us", None)
    if rate is not None:
        if not 1e3 <= rate <= 1e8:
            raise UserError(f"--wire-data-bitrate {rate:g}: accepted 1e3..1e8 bit/s")
        wire["data_bitrate"] = rate
    if lat_us is not None:
        if not 0.0 <= lat_us < 1e6:
            raise UserError(f"--wire-latency-us {lat_us:g}: accepted 0 <= us < 1e6")
        wire["peer_latency_s"] = lat_us * 1e-6
    if not (wire or getattr(args, "wire_timing", False)):
        return None
    check_wire_timing(wire, realtime=bool(getattr(args, "realtime", False)))
    return wire


def log_path_from_args(args, kind: str) -> str | None:
    from hil.recording import default_log_path

    if not (0 <= args.log_rollover < float("inf")):
        raise UserError(f"--log-rollover {args.log_rollover!r}: accepted is minutes >= 0")
    if args.no_log:
        if args.log:
            raise UserError("--log and --no-log: give one of them")
        return None
    return args.log or str(default_log_path(kind))


# --- end recording ---


def _load_config(path: str) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise UserError(f"--config {path!r}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"--config {path!r}: not valid TOML ({exc})") from None


def load_config_tables(path: str, accepted: tuple[str, ...]) -> dict[str, dict]:
    """The tables of the TOML file of ``--config``, each a dict (absent ones empty); a
    one-line UserError for an unreadable file, bad TOML or a table not in ``accepted``."""
    data = _load_config(path)
    unknown = set(data) - set(accepted)
    if unknown:
        raise UserError(
            f"--config: unknown tables {sorted(unknown)}; accepted are {', '.join(accepted)}"
        )
    return {t: dict(data.get(t, {})) for t in accepted}


def add_secoc_arg(p) -> None:
    """--secoc-key HEX|@FILE (hil run / emulate / control / soak)."""
    p.add_argument(
        "--secoc-key",
        metavar="HEX|@FILE",
        help="authenticate joint commands (SecOC, fd profile, docs/security.md) with this "
        "16..64-byte key; give the same key to both nodes",
    )


def _key(text: str | None) -> str | None:
    """The key as hex text (read from @FILE if so), checked; None if not given."""
    if text is None:
        return None
    if text.startswith("@"):
        try:
            with open(text[1:]) as f:
                text = f.read().strip()
        except OSError as exc:
            raise UserError(f"--secoc-key {text!r}: cannot read ({exc.strerror})") from None
    from canlink.secoc import SecOCError, parse_key

    try:
        parse_key(text)
    except SecOCError as exc:
        raise UserError(f"--secoc-key: {exc}") from None
    return text


def secoc_key_from_args(args) -> str | None:
    return _key(getattr(args, "secoc_key", None))


def warn_pitch(command: str, cfg, file=None) -> None:
    """Print the one-line warning of a pitching ramp on the classic profile, if any (to
    ``file``, default the current sys.stderr)."""
    from hil.session import pitch_warning, validate

    validate(cfg)
    msg = pitch_warning(cfg.ramp, cfg.profile, cfg.duration_s, cfg.seed)
    if msg:
        print(f"hil {command}: warning: {msg}", file=file or sys.stderr, flush=True)
