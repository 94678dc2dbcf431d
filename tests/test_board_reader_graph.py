"""board_reader in the graph: frames published by the test, observations on /chess/observed.

The test node renders the board (delta_vision.render) and publishes it as the camera would
(camera/color/image_raw, camera_info) with the position on /chess/board; board_reader must
accept a move only after several agreeing frames, and never for the arm in view, a knocked
piece or an illegal move.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import chess
from harness import spin_until
import pytest

pytestmark = pytest.mark.ros

ITALIAN = 'r1bqkbnr/pppp1ppp/2n5/4p3/2B1P3/5N2/PPPP1PPP/RNBQK2R b KQkq - 3 3'


def frames(fen: str) -> dict[str, Any]:
    """Render the cases of these tests once: before, after a move, arm, knocked, illegal."""
    from delta_vision import render

    scene = render.Scene.from_board(fen)
    g = scene.geometry
    b = chess.Board(fen)
    b.push_uci('g8f6')
    moved = render.Scene.from_board(b)
    x, y = g.square_xy('e5')
    arm = moved.with_robot_at((x, y, 0.44))
    (x0, y0), (x1, y1) = g.square_xy('c4'), g.square_xy('c5')
    n = math.hypot(x1 - x0, y1 - y0)
    half = 0.5 * g.piece(chess.BISHOP).height
    knocked = dataclasses.replace(scene, pieces=tuple(
        dataclasses.replace(p, lying=True, axis=((x1 - x0) / n, (y1 - y0) / n, 0.0),
                            x=p.x + half * (x1 - x0) / n, y=p.y + half * (y1 - y0) / n)
        if g.square_at(p.x, p.y) == chess.C4 else p for p in scene.pieces))
    ill = chess.Board(fen)
    ill.set_piece_at(chess.D5, ill.remove_piece_at(chess.F8))
    out: dict[str, Any] = {}
    for name, sc in (('before', scene), ('after', moved), ('arm', arm), ('knocked', knocked),
                     ('illegal', render.Scene.from_board(ill))):
        out[name] = [render.render(sc, seed=s).bgr() for s in (1, 2, 3)]
    f = render.render(scene, seed=4)
    out['corners'] = [float(v) for n_ in ('a1', 'h1', 'h8', 'a8') for v in f.corners_px[n_]]
    out['camera_info'] = f.camera.camera_info()
    return out


@pytest.fixture(scope='module')
def rendered() -> dict[str, Any]:
    return frames(ITALIAN)


class Camera:
    """Publishes the chosen frames at 10 Hz from the test node, and the position."""

    def __init__(self, node: Any, rendered: dict[str, Any]) -> None:
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import CameraInfo, Image
        from std_msgs.msg import String

        from delta_msgs.msg import BoardObservation
        from delta_runtime import topics

        self.node = node
        self.rendered = rendered
        self.show = 'before'
        self.k = 0
        self.observations: list[Any] = []
        self.debug: list[Any] = []
        self._Image = Image
        self.img_pub = node.create_publisher(Image, '/delta/camera/color/image_raw',
                                             qos_profile_sensor_data)
        self.info_pub = node.create_publisher(CameraInfo, '/delta/camera/color/camera_info',
                                              qos_profile_sensor_data)
        self.board_pub = node.create_publisher(String, '/chess/board', topics.LATCHED_QOS)
        node.create_subscription(BoardObservation, '/chess/observed', self.observations.append,
                                 topics.STATUS_QOS)
        node.create_subscription(Image, '/delta/board_reader/debug_image', self.debug.append,
                                 qos_profile_sensor_data)
        info = CameraInfo()
        for name, value in rendered['camera_info'].items():
            setattr(info, name, value)
        self.info = info
        node.create_timer(0.1, self._tick)

    def position(self, fen: str) -> None:
        from std_msgs.msg import String

        self.board_pub.publish(String(data=fen))

    def _tick(self) -> None:
        from delta_vision import image_codec

        img = self.rendered[self.show][self.k % 3]
        self.k += 1
        msg = self._Image()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = 'camera_color_optical_frame'
        for name, value in image_codec.from_bgr(img).items():
            setattr(msg, name, value)
        self.info.header = msg.header
        self.img_pub.publish(msg)
        self.info_pub.publish(self.info)

    def wait(self, predicate: Callable[[Any], bool], timeout: float, what: str,
             proc: Any) -> Any:
        start = len(self.observations)

        def found() -> bool:
            return any(predicate(o) for o in self.observations[start:])
        ok = spin_until(self.node, found, timeout)
        seen = [(o.status, o.move_uci, o.accepted, o.reason[:80])
                for o in self.observations[start:]][-6:]
        assert ok, f'no observation {what} in {timeout} s; last: {seen}\n{proc.output()[-2500:]}'
        return next(o for o in self.observations[start:] if predicate(o))


def start_reader(launcher: Any, ros_node: Any, rendered: dict[str, Any],
                 *params: str) -> tuple[Camera, Any]:
    proc = launcher.run('delta_vision', 'board_reader',
                        ros_args=['-p', 'rate:=5.0', '-p', 'frames_to_accept:=3', *params])
    cam = Camera(ros_node, rendered)
    cam.position(ITALIAN)
    launcher.wait_for_topics(ros_node, ['/chess/observed'], watch=[proc])
    return cam, proc


def test_a_move_is_accepted_after_agreeing_frames(launcher, ros_node, rendered) -> None:
    corners = '[' + ', '.join(f'{v:.2f}' for v in rendered['corners']) + ']'
    cam, proc = start_reader(launcher, ros_node, rendered, '-p', 'calibration:=corners',
                             '-p', f'corners:={corners}')
    cam.wait(lambda o: o.status == 'no_change' and o.frames_agreeing >= 3, 30.0,
             'no_change for 3 frames', proc)
    assert not any(o.accepted for o in cam.observations)
    cam.show = 'after'
    first = len(cam.observations)
    o = cam.wait(lambda o: o.accepted, 20.0, 'accepting a move', proc)
    assert (o.move_uci, o.status, o.fen_before) == ('g8f6', 'ok', ITALIAN)
    assert o.frames_agreeing >= 3 and o.confidence >= 0.9
    # nothing else was ever read, and the frames before it agreed but were not accepted
    later = cam.observations[first:]
    assert all(x.move_uci in ('', 'g8f6') for x in later)
    ok = [x for x in later if x.status == 'ok']
    assert not ok[0].accepted and ok[0].frames_agreeing == 1
    assert len(o.squares) == 64 and o.squares[chess.F6] == 'b' and o.squares[chess.G8] == '.'
    assert spin_until(ros_node, lambda: len(cam.debug) > 0, 5.0), 'no debug image'
    assert (cam.debug[-1].width, cam.debug[-1].height) == (640, 480)


def test_arm_knocked_piece_and_illegal_move_are_never_accepted(launcher, ros_node,
                                                               rendered) -> None:
    cam, proc = start_reader(launcher, ros_node, rendered)     # markers (the default)
    cam.wait(lambda o: o.status == 'no_change' and o.frames_agreeing >= 3, 30.0,
             'no_change for 3 frames (markers calibration)', proc)
    assert 'board calibrated from markers' in proc.output()
    cam.show = 'arm'
    cam.wait(lambda o: o.status == 'occluded' and o.frames_agreeing >= 3, 20.0,
             'occluded by the arm', proc)
    cam.show = 'knocked'
    cam.wait(lambda o: o.status == 'board_disagrees', 20.0, 'board_disagrees (knocked)', proc)
    cam.show = 'before'
    cam.wait(lambda o: o.status == 'no_change', 20.0, 'no_change again', proc)
    cam.show = 'illegal'
    o = cam.wait(lambda o: o.status == 'board_disagrees', 20.0,
                 'board_disagrees (illegal move)', proc)
    assert 'no legal move' in o.reason
    assert not any(x.accepted for x in cam.observations)
    assert all(x.move_uci == '' for x in cam.observations)


def test_corners_calibration_without_corners_is_refused(launcher) -> None:
    proc = launcher.run('delta_vision', 'board_reader', ros_args=['-p', 'calibration:=corners'])
    code = proc.popen.wait(timeout=30.0)
    assert code == 2, proc.output()
    assert 'calibration:=corners needs corners:=' in proc.output()


def test_the_simulated_chess_world_seen_by_sim_camera(launcher, ros_node) -> None:
    """sim_hardware world:=chess, sim_camera and board_reader: a move in the world is read."""
    import shutil

    from std_msgs.msg import String

    from delta_chess.board import BoardGeometry
    from delta_msgs.msg import BoardObservation
    from delta_msgs.srv import SetObject
    from delta_runtime import topics

    g = BoardGeometry()
    seen: list[Any] = []
    ros_node.create_subscription(BoardObservation, '/chess/observed', seen.append,
                                 topics.STATUS_QOS)
    fen_pub = ros_node.create_publisher(String, '/chess/board', topics.LATCHED_QOS)
    fen_pub.publish(String(data=chess.STARTING_FEN))
    sim = launcher.spawn([shutil.which('delta'), 'run', 'delta_hw', 'sim_hardware',
                          '--ros-args', '-p', 'world:=chess'], 'sim_hardware')
    cam = launcher.run('delta_vision', 'sim_camera', ros_args=['-p', 'rate:=5.0'])
    reader = launcher.run('delta_vision', 'board_reader', ros_args=['-p', 'rate:=5.0'])
    procs = [sim, cam, reader]

    def wait(pred: Callable[[Any], bool], timeout: float, what: str) -> Any:
        start = len(seen)
        launcher.wait_for(lambda: spin_until(ros_node, lambda: any(
            pred(o) for o in seen[start:]), 0.2), timeout, what, procs)
        return next(o for o in seen[start:] if pred(o))

    wait(lambda o: o.status == 'no_change' and o.frames_agreeing >= 3, 120.0,
         'the start position read as no change')
    client = ros_node.create_client(SetObject, '/delta/world/set_object')
    assert client.wait_for_service(timeout_sec=20.0)

    def move(name: str, square: str) -> None:
        req = SetObject.Request(operation=SetObject.Request.MOVE)
        req.object.name = name
        req.object.position.x, req.object.position.y = g.square_xy(square)
        fut = client.call_async(req)
        assert spin_until(ros_node, fut.done, 10.0) and fut.result().success

    move('white_pawn_e2', 'e4')
    o = wait(lambda o: o.accepted, 30.0, 'e2e4 accepted')
    assert (o.move_uci, o.fen_before) == ('e2e4', chess.STARTING_FEN)
    # the planner would now publish the new position; instead the board goes back and a
    # knight jumps where it cannot
    move('white_pawn_e2', 'e2')        # names stay: the pawn that went to e4 goes back
    wait(lambda o: o.status == 'no_change', 30.0, 'the start position again')
    move('white_knight_g1', 'g3')
    wait(lambda o: o.status == 'board_disagrees', 30.0, 'board_disagrees for Ng1-g3')
    assert sum(o.accepted for o in seen) >= 1
    assert all(o.move_uci in ('', 'e2e4') for o in seen)
