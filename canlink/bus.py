"""Opening a python-can bus from a one-line spec string (see docs/protocol.md, "Buses").

udp_multicast specs open `LocalUdpMulticastBus`: python-can's udp_multicast on the wire (one
msgpack map per datagram, so stock python-can peers and it hear each other), cheaper per frame,
and without the echo of its own frames.
"""

from __future__ import annotations

import ctypes
import importlib.util
import ipaddress
import select
import socket
import struct
import time

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message

try:
    import msgpack
except ImportError:  # udp_multicast specs then fail in _parse with a one-line message
    msgpack = None

DEFAULT_BUS_SPEC = "udp_multicast:ff11:7079:7468:6f6e:6465:6d6f:6d63:6173@43113"
"""Interface-local IPv6 multicast: no root, no kernel module, never leaves the host."""

DEFAULT_UDP_PORT = 43113
#: Receive queue asked for on udp_multicast buses (bytes; capped by net.core.rmem_max).
RECEIVE_BUFFER_BYTES = 4 << 20
_ACCEPTED = (
    "accepted: socketcan:CHANNEL, udp_multicast:GROUP[@PORT] (GROUP in ff11::/16), "
    "virtual:NAME, config, or INTERFACE:CHANNEL with a python-can interface"
)
_LOCAL_SCOPE = ipaddress.ip_network("ff11::/16")


class BusSpecError(ValueError):
    """A bus spec string that cannot be opened; the message is one line."""


def parse_udp_multicast(rest: str, spec: str) -> tuple[str, int]:
    """(group, port) of the part after 'udp_multicast:'; only ff11::/16 groups are accepted."""
    group, sep, port_s = rest.partition("@")
    port = DEFAULT_UDP_PORT
    if sep:
        if not port_s.isdigit() or not 1 <= int(port_s) <= 65535:
            raise BusSpecError(f"bus spec {spec!r}: port {port_s!r} is not 1..65535")
        port = int(port_s)
    try:
        addr = ipaddress.ip_address(group.strip("[]"))
    except ValueError:
        raise BusSpecError(
            f"bus spec {spec!r}: {group!r} is not an IP address; only interface-local IPv6 "
            "multicast groups ff11::/16 are accepted"
        ) from None
    if addr.version != 6 or addr not in _LOCAL_SCOPE:
        raise BusSpecError(
            f"bus spec {spec!r}: group {group} refused; only interface-local IPv6 multicast "
            "groups ff11::/16 are accepted, so frames can never leave this host"
        )
    return str(addr), port


def _parse(spec: str) -> tuple[str | None, str | None, dict]:
    if not isinstance(spec, str) or not spec.strip():
        raise BusSpecError(f"bus spec {spec!r}: empty; {_ACCEPTED}")
    spec = spec.strip()
    if spec == "config":
        return None, None, {}
    interface, sep, channel = spec.partition(":")
    if not sep or not interface or not channel:
        raise BusSpecError(f"bus spec {spec!r}: malformed; {_ACCEPTED}")
    if interface == "udp_multicast":
        group, port = parse_udp_multicast(channel, spec)
        if importlib.util.find_spec("msgpack") is None:
            raise BusSpecError(
                f"bus spec {spec!r}: python-can's udp_multicast needs the msgpack package "
                "(pip install msgpack); or use virtual:NAME within one process"
            )
        return interface, group, {"port": port}
    if interface not in can.interfaces.VALID_INTERFACES:
        raise BusSpecError(f"bus spec {spec!r}: unknown interface {interface!r}; {_ACCEPTED}")
    if interface == "socketcan" and not hasattr(socket, "AF_CAN"):
        raise BusSpecError(
            f"bus spec {spec!r}: this system has no AF_CAN sockets (SocketCAN needs Linux); "
            "use udp_multicast:ff11::... or virtual:NAME"
        )
    return interface, channel, {}


def open_bus_check(spec: str) -> None:
    """Validate `spec` without opening anything; raise BusSpecError (one line) if it is bad.

    Catches what can be known up front (syntax, interface name, multicast scope, AF_CAN,
    msgpack); a device that is missing only shows when `open_bus` opens it.
    """
    _parse(spec)


def open_bus(spec: str, *, fd: bool = True, receive_own_messages: bool = False) -> can.BusABC:
    """Open the bus named by `spec` (see module doc); fd=True opens it for CAN FD frames.

    On every interface a node hears its own frames only with receive_own_messages=True (on
    udp_multicast that is `LocalUdpMulticastBus`'s doing: stock python-can always echoes them).
    Receivers still ignore their own IDs, for buses opened any other way.
    """
    interface, channel, kwargs = _parse(spec)
    try:
        if interface is None:
            return can.Bus()
        if interface == "udp_multicast":
            return LocalUdpMulticastBus(
                channel, fd=fd, hop_limit=1, receive_own_messages=receive_own_messages, **kwargs
            )
        if interface == "virtual":
            protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
            return can.Bus(
                interface=interface,
                channel=channel,
                receive_own_messages=receive_own_messages,
                protocol=protocol,
            )
        return can.Bus(
            interface=interface, channel=channel, fd=fd, receive_own_messages=receive_own_messages
        )
    except BusSpecError:
        raise
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BusSpecError(f"bus spec {spec!r}: cannot open ({first})") from exc


# --- udp_multicast ------------------------------------------------------------------------


_MSG_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)
_TIMESPEC = struct.Struct("@ll")
_SO_ATTACH_FILTER = getattr(socket, "SO_ATTACH_FILTER", 26)


# Classic BPF over a UDP datagram as a socket filter sees it: the UDP header at offset 0, then
# python-can's msgpack map of the Message (pack_message): 0x8b (map of 11) at 8, the
# "timestamp" float64 marker 0xcb at 19, the arbitration_id value at 43 (positive fixint, or
# 0xcc / 0xcd / 0xce followed by 1 / 2 / 4 big-endian bytes).
_LD_H_ABS, _LD_B_ABS, _LD_W_ABS = 0x28, 0x30, 0x20
_JEQ, _JGT, _JA, _RET, _AND, _ST, _LD_MEM = 0x15, 0x25, 0x05, 0x06, 0x54, 0x02, 0x60
_KEEP, _DROP = 0xFFFFFFFF, 0


def _filter_program(own_port: int | None, ids: list[tuple[int, int]] | None) -> list[tuple]:
    """A socket filter: drop datagrams from UDP source port `own_port` (this bus's own frames
    looped back), and, with `ids` ((can_id, mask) pairs), keep only python-can frames whose
    arbitration ID matches one (id & mask == can_id & mask). A datagram that is not laid out as
    python-can's pack_message lays it out is kept (the software filter decides)."""
    prog: list[list] = []
    if own_port is not None:
        prog += [[_LD_H_ABS, 0, 0, 0], [_JEQ, 0, 1, own_port], [_RET, 0, 0, _DROP]]
    if not ids:
        return [tuple(i) for i in prog + [[_RET, 0, 0, _KEEP]]]
    # labels resolved below: "keep", "match"
    body: list[list] = [
        [_LD_B_ABS, 0, 0, 8],
        [_JEQ, 0, "keep", 0x8B],
        [_LD_B_ABS, 0, 0, 19],
        [_JEQ, 0, "keep", 0xCB],
        [_LD_B_ABS, 0, 0, 43],
        [_JGT, 0, "match", 0x7F],  # positive fixint: A is the id
        [_JEQ, 0, 2, 0xCC],
        [_LD_B_ABS, 0, 0, 44],
        [_JA, 0, 0, "match"],
        [_JEQ, 0, 2, 0xCD],
        [_LD_H_ABS, 0, 0, 44],
        [_JA, 0, 0, "match"],
        [_JEQ, 0, "keep", 0xCE],
        [_LD_W_ABS, 0, 0, 44],
        "match",
        [_ST, 0, 0, 0],
    ]
    for can_id, mask in ids:
        body += [[_LD_MEM, 0, 0, 0], [_AND, 0, 0, mask], [_JEQ, "keep", 0, can_id & mask]]
    body += [[_RET, 0, 0, _DROP], "keep", [_RET, 0, 0, _KEEP]]
    labels, out = {}, []
    for item in body:
        if isinstance(item, str):
            labels[item] = len(out)
        else:
            out.append(item)
    for i, ins in enumerate(out):
        for j in (1, 2):  # jt, jf relative to the next instruction
            if isinstance(ins[j], str):
                ins[j] = labels[ins[j]] - i - 1
        if isinstance(ins[3], str):  # ja: k is the offset
            ins[3] = labels[ins[3]] - i - 1
    return [tuple(i) for i in prog + out]


def _attach_filter(sock: socket.socket, prog: list[tuple]) -> bool:
    """Attach classic BPF `prog` ((code, jt, jf, k) tuples) to `sock`; False if not possible."""
    code = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *i) for i in prog))
    try:  # struct sock_fprog {unsigned short len; struct sock_filter *filter;}; copied in
        fprog = struct.pack("HP", len(prog), ctypes.addressof(code))
        sock.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER, fprog)
    except OSError:
        return False
    return True


def _drop_source_port(sock: socket.socket, port: int) -> bool:
    """Attach a classic BPF filter to UDP socket `sock` that drops datagrams from source port
    `port` (a UDP socket filter sees the UDP header at offset 0). False if not possible."""
    return _attach_filter(sock, _filter_program(port, None))


def _multicast_ifindex(group: str) -> int | None:
    """Index of the interface the kernel's routes send `group` out of (IPv6 multicast), from
    /proc/net/ipv6_route: connect() to an interface-local group needs it. None if unknown."""
    try:
        with open("/proc/net/ipv6_route") as f:
            rows = [line.split() for line in f]
    except OSError:
        return None
    want = ipaddress.ip_address(group)
    best = None
    for r in rows:
        if len(r) < 10:
            continue
        net = ipaddress.ip_network((int(r[0], 16), int(r[1], 16)))
        if want in net and (best is None or net.prefixlen > best[0]):
            best = (net.prefixlen, r[9])
    if best is None:
        return None
    try:
        return socket.if_nametoindex(best[1])
    except OSError:
        return None


class _Packer:
    """python-can's pack_message, byte for byte, from a template per frame kind: the msgpack map
    differs only in the timestamp (a float64 at a fixed place) and the data bytes."""

    _MAX = 4096

    def __init__(self) -> None:
        self._tpl: dict[tuple, tuple[bytes, bytes] | None] = {}
        self._dbl = struct.Struct(">d")

    def _template(self, msg: can.Message) -> tuple[bytes, bytes] | None:
        n = len(msg.data)
        marker = b"\xab" * n
        probe = can.Message(
            timestamp=0.0,
            arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
            channel=msg.channel,
            dlc=msg.dlc,
            data=marker,
            is_fd=msg.is_fd,
            bitrate_switch=msg.bitrate_switch,
            error_state_indicator=msg.error_state_indicator,
            check=False,
        )
        full = pack_message(probe)
        bin_head = (b"\xc4" + bytes([n])) if n < 256 else None
        if not n or bin_head is None or not full.startswith(_TS_HEAD + bytes(8)):
            return None
        i = full.find(bin_head + marker)
        if i < 0 or full.find(bin_head + marker, i + 1) >= 0:
            return None
        i += 2
        return full[len(_TS_HEAD) + 8 : i], full[i + n :]

    def pack(self, msg: can.Message) -> bytes:
        data = msg.data
        key = (
            msg.arbitration_id,
            msg.is_extended_id,
            msg.is_remote_frame,
            msg.is_error_frame,
            msg.channel,
            msg.dlc,
            len(data),
            msg.is_fd,
            msg.bitrate_switch,
            msg.error_state_indicator,
        )
        tpl = self._tpl.get(key, False)
        if tpl is False:
            tpl = self._template(msg) if len(self._tpl) < self._MAX else None
            self._tpl[key] = tpl
        if tpl is None or type(msg.timestamp) is not float:
            return pack_message(msg)
        mid, tail = tpl
        return b"".join((_TS_HEAD, self._dbl.pack(msg.timestamp), mid, bytes(data), tail))


_TS_HEAD = b"\x8b\xa9timestamp\xcb"


class LocalUdpMulticastBus(UdpMulticastBus):
    """python-can's udp_multicast with the same datagrams, cheaper per frame, no own echo.

    Wire: each datagram is python-can's msgpack map of one Message (its own pack_message), so
    stock ``can.Bus(interface="udp_multicast")`` peers and this bus exchange frames both ways.

    Differences from the stock bus, all local to this process:

    - Frames go out of a second socket on an ephemeral port, so their UDP source port is this
      bus's own (stock peers send from the group port). Datagrams from that port are this bus's
      own frames looped back by the multicast group: a socket filter drops them in the kernel
      (recv drops them too, where the filter cannot be attached), unless
      ``receive_own_messages=True`` (stock python-can always hands them back and refuses True).
    - recv reads at once when a datagram is waiting and only waits in select() when none is.
    - Received Messages are built without python-can's ``check=True`` validation (stock raises
      CanOperationError on an inconsistent frame); receivers check ID, length and CRC anyway.
    """

    def __init__(
        self,
        channel: str = UdpMulticastBus.DEFAULT_GROUP_IPv6,
        port: int = DEFAULT_UDP_PORT,
        hop_limit: int = 1,
        receive_own_messages: bool = False,
        fd: bool = True,
        **kwargs,
    ) -> None:
        super().__init__(channel=channel, port=port, hop_limit=hop_limit, fd=fd, **kwargs)
        mc = self._multicast
        self._rx = mc._socket
        self._dest = mc._send_destination
        self._keep_own = bool(receive_own_messages)
        family = self._rx.family
        tx = socket.socket(family, socket.SOCK_DGRAM)
        try:
            hops = struct.pack("@I", hop_limit)
            if family == socket.AF_INET6:
                tx.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, hops)
                tx.bind(("::", 0))
            else:
                tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, hops)
                tx.bind(("0.0.0.0", 0))
            self.own_port: int = tx.getsockname()[1]
            """UDP source port of this bus's frames (never the group port: that one is bound)."""
        except OSError as exc:
            tx.close()
            mc.shutdown()
            raise can.CanInitializationError("could not create the sending socket") from exc
        self._tx = tx
        # A deep receive queue: a node stalled by its machine for tens of ms (a loaded host)
        # finds the frames of those cycles waiting, not dropped by a full 208 KiB default queue
        # (about 30 cycles of traffic). The kernel caps the request at net.core.rmem_max.
        try:
            self._rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        except OSError:
            pass
        # connect() where the kernel's route for the group is known: no route lookup per frame
        ifindex = _multicast_ifindex(self._dest[0]) if family == socket.AF_INET6 else None
        self._connected = False
        if ifindex is not None:
            try:
                tx.connect((self._dest[0], self._dest[1], 0, ifindex))
                self._connected = True
            except OSError:
                pass
        self._packer = _Packer()
        self._send_fn = tx.send if self._connected else (lambda b: tx.sendto(b, self._dest))
        self.kernel_filter = not self._keep_own and _drop_source_port(self._rx, self.own_port)
        """True if the kernel drops the own frames (else recv does, one system call each)."""
        self.kernel_id_filter = False
        """True if the kernel also drops frames that match none of the bus's filters."""
        if self._filters:
            self._apply_filters(self._filters)
        self._ancsize = mc.received_ancillary_buffer_size
        self._bufsize = mc.max_buffer

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd and self._can_protocol is not can.CanProtocol.CAN_FD:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = self._packer.pack(msg)
        try:
            if self._send_fn(data) < len(data):
                raise can.CanTimeoutError()
        except OSError as exc:
            raise can.CanOperationError(f"failed to send via socket ({exc})") from exc

    def _apply_filters(self, filters) -> None:
        """python-can's filters, also in the kernel (an acceptance filter, as a CAN controller
        has): datagrams of frames no filter matches are dropped before they wake this node.
        BusABC still checks each received frame against the filters (the kernel program is a
        superset where a filter's "extended" flag matters)."""
        if "own_port" not in self.__dict__:  # BusABC.__init__: applied at the end of ours
            raise NotImplementedError
        ids = None
        if filters:
            ids = [(int(f["can_id"]), int(f["can_mask"])) for f in filters]
        own = None if self._keep_own else self.own_port
        self.kernel_id_filter = bool(ids) and _attach_filter(self._rx, _filter_program(own, ids))
        if not self.kernel_id_filter:
            self.kernel_filter = own is not None and _drop_source_port(self._rx, own)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        sock, own, keep_own = self._rx, self.own_port, self._keep_own
        deadline = None
        while True:
            try:
                data, anc, _, addr = sock.recvmsg(self._bufsize, self._ancsize, _MSG_DONTWAIT)
            except BlockingIOError:
                wait = None
                if timeout is not None:
                    now = time.monotonic()
                    if deadline is None:
                        deadline = now + timeout
                    wait = deadline - now
                    if wait <= 0:
                        return None, False
                try:
                    if not select.select((sock,), (), (), wait)[0]:
                        return None, False
                except OSError as exc:
                    raise can.CanOperationError(f"Failed to wait for IP/UDP socket: {exc}") from exc
                continue
            except OSError as exc:
                raise can.CanOperationError("failed to receive via socket") from exc
            if addr[1] == own and not keep_own:
                continue
            try:
                fields = msgpack.unpackb(data, raw=False)
                if anc:
                    sec, nsec = _TIMESPEC.unpack_from(anc[0][2])
                    fields["timestamp"] = sec + nsec * 1e-9
                else:
                    fields["timestamp"] = time.time()
                msg = can.Message(**fields)
            except Exception as exc:
                raise can.CanOperationError("could not unpack received message") from exc
            if msg.is_fd and self._can_protocol is not can.CanProtocol.CAN_FD:
                continue  # as the stock bus: an FD frame does not exist on a classic bus
            return msg, False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """As BusABC.recv; without filters it skips BusABC's retry loop (the wait is here)."""
        if self._filters is not None:
            return super().recv(timeout)
        return self._recv_internal(timeout)[0]

    def shutdown(self) -> None:
        super().shutdown()
        try:
            self._tx.close()
        except OSError:
            pass
