"""`studio stream-bvh FILE`: replay a BVH motion file as an IMU-style pose stream.

Connects to the studio's ``/ws/pose`` WebSocket, sends the calibration frame
(``--calibrate-frame``, default 0) and calibrates on it, then streams the clip from its start at
the file's frame rate times ``--rate-scale``. What the calibration frame stands for is
``--calibrate-pose``: by default ``measured``, the robot pose whose limbs point where the
file's bones point in that frame (elbow angle from the forearm's direction); ``tpose`` /
``apose`` for a performer holding one; ``initial`` for a file made in the robot's initial pose.
Joints are mapped to segments by the built-in skeleton profiles, or by ``--map JOINT=SEGMENT``.
Server error replies are printed on stderr.

Never silent: before streaming it makes the pose stream the studio's active source through the
HTTP API beside the socket (and says so), or exits with the studio's reason when it cannot (a
browser holds control: pass its ``--client-id``); at the end it says how far each arm moved.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
from pathlib import Path
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

from studio.commands.exceptions import CommandError
from studio.core.progress import bar

DEFAULT_URL = "ws://127.0.0.1:8000/ws/pose"
CONNECT_TIMEOUT_S = 5.0
CALIBRATE_POSES = ("measured", "tpose", "apose", "initial", "frame0")


def register(parser: argparse.ArgumentParser) -> None:
    from studio.teleop.bvh import shipped_bvh_path

    parser.add_argument("file", type=Path, nargs="?", default=None, metavar="FILE",
                        help="BVH file whose arm joints follow a known convention (Perception Neuron / Axis, "
                             "Mixamo, CMU / mocap-bank, Unity / Blender) or are mapped with --map "
                             f"(default: the shipped {shipped_bvh_path().name})")
    parser.add_argument("--map", action="append", default=[], metavar="JOINT=SEGMENT", dest="segment_map",
                        help="the file's joint JOINT is segment SEGMENT (LeftArm, LeftForeArm, LeftHand, RightArm, "
                             "RightForeArm, RightHand, Spine = the torso); repeatable; overrides the detected profile")
    parser.add_argument("--calibrate-frame", type=int, default=0, metavar="N",
                        help="calibrate on frame N (sent first; then the clip plays from its start; default 0)")
    parser.add_argument("--calibrate-pose", choices=CALIBRATE_POSES, default="measured",
                        help="what the calibration frame stands for: measured (default: the robot pose matching the "
                             "file's bone directions in that frame), tpose, apose (the performer holds one, palms "
                             "down), initial (the frame is in the robot's initial pose), frame0 (measured on frame 0, "
                             "whatever --calibrate-frame says)")
    parser.add_argument("--url", default=DEFAULT_URL, help=f"pose-stream WebSocket (default {DEFAULT_URL})")
    parser.add_argument("--loop", action="store_true", help="start over at the end, until interrupted")
    parser.add_argument("--rate-scale", type=float, default=1.0, metavar="X",
                        help="play X times as fast as the file's frame rate (default 1)")
    parser.add_argument("--token", default=None, help="the server's access token (needed off loopback)")
    parser.add_argument("--client-id", default=None, metavar="ID",
                        help="the control-lock holder's client id, when a browser holds control")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from studio.teleop.bvh import load_bvh, shipped_bvh_path
    from studio.teleop.exceptions import BvhError, SkeletonError
    from studio.teleop.skeleton import parse_map_option

    if args.calibrate_pose == "frame0":  # the performer's own pose on the clip's first frame
        if args.calibrate_frame != 0:
            raise CommandError(f"--calibrate-pose frame0 calibrates on frame 0; drop --calibrate-frame "
                               f"{args.calibrate_frame} or give --calibrate-pose measured")
        args.calibrate_pose = "measured"
    if not (math.isfinite(args.rate_scale) and args.rate_scale > 0):
        raise CommandError(f"--rate-scale must be a positive number, got {args.rate_scale}")
    path = args.file if args.file is not None else shipped_bvh_path()
    try:
        explicit = parse_map_option(args.segment_map)
        motion = load_bvh(path)
        try:
            mapping = motion.mapping(explicit)
            motion.require_arms(mapping)
        except BvhError as exc:
            raise BvhError(f"{path}: {exc}") from None
        if not 0 <= args.calibrate_frame < motion.n_frames:
            raise BvhError(f"--calibrate-frame must be a frame of {path}: 0..{motion.n_frames - 1}, "
                           f"got {args.calibrate_frame}")
    except (BvhError, SkeletonError) as exc:
        raise CommandError(str(exc)) from None
    calibrate: dict = {"type": "calibrate"}
    if args.calibrate_pose != "initial":
        calibrate["pose"] = args.calibrate_pose
    # calibration wants the performer facing +z: turn the whole clip so they do at the calibration frame
    facing = motion.facing_correction(args.calibrate_frame, mapping)
    if args.calibrate_pose == "measured":
        bones = motion.bone_directions(args.calibrate_frame, mapping, facing)
        calibrate["bones"] = {s: [round(float(v), 6) for v in d] for s, d in bones.items()}
    url = _with_query(args.url, token=args.token, client_id=args.client_id)
    studio = _StudioApi(args.url, args.token, args.client_id)
    watch = studio.select_pose_source()  # never silent: frames to a source that does not drive move nothing
    sent = asyncio.run(_stream(motion, mapping, facing, args.calibrate_frame, json.dumps(calibrate), url, args.url,
                               args.token, args.loop, args.rate_scale))
    moved = watch.finish() if watch is not None else None
    profile = f"profile {mapping.profile}, " if mapping.profile else ""
    print(f"streamed {sent} frames ({sent * motion.frame_time_s:.1f} s of motion, {profile}segments "
          f"{', '.join(f'{s}={j}' if s != j else s for s, j in mapping.joints.items())}, "
          f"calibrated on frame {args.calibrate_frame} as {args.calibrate_pose}) to {args.url}")
    if moved is not None:
        print(moved)
    return 0


class _StudioApi:
    """The studio's HTTP API beside its ``/ws/pose`` (the same host and port): the active source,
    the joint angles."""

    def __init__(self, ws_url: str, token: str | None, client_id: str | None) -> None:
        parts = urlsplit(ws_url)
        scheme = {"ws": "http", "wss": "https"}.get(parts.scheme, parts.scheme)
        self.base = urlunsplit((scheme, parts.netloc, "", "", ""))
        self.headers = {"Content-Type": "application/json"}
        if token:
            self.headers["Authorization"] = f"Bearer {token}"
        if client_id:
            self.headers["X-Studio-Client"] = client_id

    def request(self, path: str, body: dict | None = None) -> dict:
        import urllib.request

        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, headers=self.headers,
                                     method="GET" if body is None else "POST")
        with urllib.request.urlopen(req, timeout=CONNECT_TIMEOUT_S) as response:
            return json.loads(response.read())

    def select_pose_source(self) -> _MovementWatch | None:
        """Make the pose stream the active source if it is not (and say so); None where no studio API
        answers beside the socket (a bare pose relay: nothing to select, nothing to watch).

        Raises:
            CommandError: The studio refused (another browser holds control): the robot would not move.
        """
        import urllib.error

        unchecked = "the active source is not checked and the robot's movement is not reported"
        try:
            state = self.request("/api/state")
            source = state["source"]
        except urllib.error.HTTPError as exc:
            why = "refused the token" if exc.code in (401, 403) else "answered"
            print(f"note: the HTTP API at {self.base} {why} (HTTP {exc.code}): {unchecked}", file=sys.stderr)
            return None
        except (ValueError, KeyError, TypeError):
            print(f"note: no studio API at {self.base}: {unchecked}", file=sys.stderr)
            return None
        except OSError:
            return None  # nothing listens there: connecting to the socket says so
        if source != "pose_stream":
            try:
                self.request("/api/source", {"source": "pose_stream"})
            except urllib.error.HTTPError as exc:
                raise CommandError(f"cannot make the pose stream the active source ({source} drives): "
                                   f"{_error_text(exc)}; the robot would not move") from None
            except OSError as exc:
                raise CommandError(f"cannot make the pose stream the active source at {self.base}: {exc}") from None
            print(f"selected the pose_stream source (it was {source})", file=sys.stderr)
        return _MovementWatch(self, state["joint_angles_rad"]).start()


def _error_text(exc) -> str:
    try:
        return json.loads(exc.read()).get("error") or f"HTTP {exc.code}"
    except (ValueError, AttributeError, OSError):
        return f"HTTP {exc.code}"


class _MovementWatch:
    """How far the robot's joints went while the clip streamed (the studio's state, read 4 times a second)."""

    PERIOD_S = 0.25

    def __init__(self, api: _StudioApi, first_angles_rad: list[float]) -> None:
        import threading

        self.api = api
        self.low = list(first_angles_rad)
        self.high = list(first_angles_rad)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="stream-bvh-watch", daemon=True)

    def start(self) -> _MovementWatch:
        self._thread.start()
        return self

    def _sample(self) -> None:
        try:
            angles = self.api.request("/api/state")["joint_angles_rad"]
        except (OSError, ValueError, KeyError, TypeError):
            return
        self.low = [min(a, b) for a, b in zip(self.low, angles)]
        self.high = [max(a, b) for a, b in zip(self.high, angles)]

    def _watch(self) -> None:
        while not self._stop.wait(self.PERIOD_S):
            self._sample()

    def finish(self) -> str:
        """Stop watching; a line saying how far each arm moved (its joint that moved most)."""
        self._stop.set()
        self._thread.join(2.0)
        self._sample()
        spans = [math.degrees(h - lo) for lo, h in zip(self.low, self.high)]
        parts = []
        for arm, offset in (("left", 0), ("right", 7)):
            arm_spans = spans[offset:offset + 7]
            j = max(range(7), key=arm_spans.__getitem__)
            parts.append(f"{arm} arm up to {arm_spans[j]:.1f}° (j{j + 1})")
        if max(spans) < MOVED_DEG:
            return (f"the robot did not move ({', '.join(parts)}): was the stream calibrated, and did the "
                    "server's replies above say why frames were ignored?")
        return "the robot moved: " + ", ".join(parts)


#: below this range on every joint, the robot is said not to have moved
MOVED_DEG = 0.5


def _with_query(url: str, **params: str | None) -> str:
    """``url`` with the given query parameters set (those that are not None)."""
    given = {k: v for k, v in params.items() if v}
    if not given:
        return url
    parts = urlsplit(url)
    query = [(k, v) for k, v in parse_qsl(parts.query) if k not in given] + list(given.items())
    return urlunsplit(parts._replace(query=urlencode(query)))


def _describe_reply(raw: str | bytes) -> tuple[str | None, str | None]:
    """A server reply's ``code`` (``calibrated``, ``not_calibrated``, ...; None where it has none)
    and a line for it worth showing (errors; None for status chatter)."""
    try:
        reply = json.loads(raw)
    except (ValueError, TypeError):
        return None, f"server: {raw!r}"
    if not isinstance(reply, dict):
        return None, None
    code = reply.get("code")
    if reply.get("type") == "error" or "error" in reply and reply["error"]:
        shown = f" [{code}]" if code else ""
        return code, f"server error{shown}: {reply.get('error') or reply}"
    return code, None


def _frames(motion, mapping, facing, calibrate_frame: int, loop: bool):
    """The calibration frame first (seq 0, ``None`` after it: the cue to calibrate), then the clip
    from its start; with ``calibrate_frame`` 0 the clip's frame 0 is the calibration frame."""
    frames = motion.pose_frames(loop=loop, start_seq=0 if calibrate_frame == 0 else 1, mapping=mapping, facing=facing)
    if calibrate_frame == 0:
        yield next(frames)
    else:
        from studio.teleop.pose_stream import PoseFrame

        orientations = motion.segment_orientations_wxyz(mapping, facing)
        yield PoseFrame(t=0.0, seq=0, segments={s: tuple(float(v) for v in q[calibrate_frame])
                                                 for s, q in orientations.items()})
    yield None
    yield from frames


async def _stream(motion, mapping, facing, calibrate_frame: int, calibrate_json: str, url: str, shown_url: str,
                  token: str | None, loop: bool, rate_scale: float) -> int:
    from websockets.asyncio.client import connect
    from websockets.exceptions import (
        ConnectionClosed,
        InvalidHandshake,
        InvalidStatus,
        InvalidURI,
    )

    from studio.server.messages.pose import CalibrateMessage, PoseMessage

    CalibrateMessage.model_validate_json(calibrate_json)  # what is sent is what the server validates

    headers = {"Authorization": f"Bearer {token}"} if token else None
    try:
        ws = await connect(url, additional_headers=headers, open_timeout=CONNECT_TIMEOUT_S, proxy=None)
    except InvalidURI:
        raise CommandError(f"not a WebSocket URL: {shown_url} (expected ws://HOST:PORT/ws/pose)") from None
    except InvalidStatus as exc:
        status = exc.response.status_code
        hint = " (wrong or missing --token?)" if status in (401, 403) else ""
        raise CommandError(f"server at {shown_url} refused the connection: HTTP {status}{hint}") from None
    except (OSError, TimeoutError, InvalidHandshake) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else (str(exc) or type(exc).__name__)
        raise CommandError(f"cannot connect to {shown_url}: {reason}") from None

    async def print_replies() -> None:
        calibrated = False  # the calibration frame goes out before the calibrate: its "not calibrated" is expected
        try:
            async for raw in ws:
                code, line = _describe_reply(raw)
                calibrated = calibrated or code == "calibrated"
                if line and not (code == "not_calibrated" and not calibrated):
                    print(line, file=sys.stderr, flush=True)
        except ConnectionClosed:
            pass

    receiver = asyncio.create_task(print_replies())
    sent = 0
    progress = bar(total=None if loop else motion.n_frames + (calibrate_frame != 0), desc="stream-bvh", unit="frame")
    clock = asyncio.get_running_loop().time
    try:
        start = clock()
        for frame in _frames(motion, mapping, facing, calibrate_frame, loop):
            if frame is None:
                await ws.send(calibrate_json)
                continue
            delay = start + frame.t / rate_scale - clock()
            if delay > 0:
                await asyncio.sleep(delay)
            # through the wire model, so what is sent is what the server validates against
            msg = PoseMessage(t=frame.t, seq=frame.seq, segments=dict(frame.segments))
            await ws.send(msg.model_dump_json(exclude={"type"}))
            sent += 1
            progress.update(1)
        await asyncio.sleep(0.2)  # let the last replies arrive
    except ConnectionClosed as exc:
        rcvd = exc.rcvd
        why = f"code {rcvd.code}" + (f": {rcvd.reason}" if rcvd.reason else "") if rcvd else "no close frame"
        raise CommandError(f"server closed the connection after {sent} frames ({why})") from None
    finally:
        progress.close()
        await ws.close()
        receiver.cancel()
        try:
            await receiver
        except asyncio.CancelledError:
            pass
    return sent
