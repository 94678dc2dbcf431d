"""`delta vision infer-move` and `read-board` on saved images: JSON out, bad arguments exit 2."""

import json
from pathlib import Path

import chess
import cv2
import pytest
from synthetic import draw

from delta_bringup import cli as delta_cli
from delta_vision import cli

START = chess.STARTING_FEN


@pytest.fixture(scope='module')
def images(tmp_path_factory: pytest.TempPathFactory) -> dict:
    d = tmp_path_factory.mktemp('cli')
    before, corners = draw(START, seed=1)
    b = chess.Board()
    b.push_uci('g1f3')
    after, _ = draw(b.fen(), seed=2)
    cv2.imwrite(str(d / 'before.png'), before)
    cv2.imwrite(str(d / 'after.jpg'), after, [cv2.IMWRITE_JPEG_QUALITY, 80])
    cv2.imwrite(str(d / 'small.png'), cv2.resize(before, (320, 240)))
    (d / 'junk.png').write_bytes(b'not an image')
    return {'dir': d, 'corners': [f'{v:.2f}' for v in corners.ravel()]}


def run(capsys: pytest.CaptureFixture, argv: list) -> tuple[int, str, str]:
    code = delta_cli.main(['vision', *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_infer_move_prints_one_json_object(images: dict, capsys: pytest.CaptureFixture) -> None:
    d = images['dir']
    for extra in ([], ['--before', str(d / 'before.png')]):
        code, out, err = run(capsys, ['infer-move', '--image', str(d / 'after.jpg'), '--fen',
                                      START, '--corners', *images['corners'], *extra])
        assert code == 0, err
        assert out.count('\n') == 1
        res = json.loads(out)
        assert {'move', 'status', 'confidence', 'alternatives'} <= set(res)
        assert (res['move'], res['status']) == ('g1f3', 'ok')
        assert 0.9 <= res['confidence'] <= 1.0
        assert all(len(a) == 2 and isinstance(a[1], float) for a in res['alternatives'])


def test_degenerate_corners_are_a_no_board_answer(images: dict,
                                                  capsys: pytest.CaptureFixture) -> None:
    code, out, _ = run(capsys, ['infer-move', '--image', str(images['dir'] / 'after.jpg'),
                                '--fen', START, '--corners', *['5'] * 8])
    assert code == 0
    res = json.loads(out)
    assert (res['move'], res['status']) == (None, 'no_board')


@pytest.mark.parametrize('argv, words', [
    (['infer-move', '--image', 'IMG', '--corners', *['1'] * 8], '--fen'),
    (['infer-move', '--image', 'IMG', '--fen', START, '--corners', *['1'] * 7], 'corners'),
    (['infer-move', '--image', 'IMG', '--fen', START, '--corners', *['x'] * 8], 'invalid float'),
    (['infer-move', '--image', 'JUNK', '--fen', START, '--corners', *['1'] * 8], 'cannot read'),
    (['infer-move', '--image', 'NOPE', '--fen', START, '--corners', *['1'] * 8], 'cannot read'),
    (['infer-move', '--image', 'IMG', '--fen', 'rnbqk/8 w', '--corners', *['1'] * 8],
     'invalid --fen'),
    (['infer-move', '--image', 'IMG', '--before', 'SMALL', '--fen', START,
      '--corners', *['1'] * 8], 'same camera'),
    (['read-board', '--image', 'IMG'], 'corners'),
    (['explode'], 'invalid choice'),
])
def test_bad_arguments_give_one_error_line_and_exit_2(
        images: dict, capsys: pytest.CaptureFixture, argv: list, words: str) -> None:
    d = images['dir']
    subst = {'IMG': str(d / 'after.jpg'), 'JUNK': str(d / 'junk.png'),
             'NOPE': str(d / 'missing.png'), 'SMALL': str(d / 'small.png')}
    code, out, err = run(capsys, [subst.get(a, a) for a in argv])
    assert code == 2
    assert out == ''
    assert err.count('\n') == 1 and words in err


def test_read_board_prints_each_square(images: dict, capsys: pytest.CaptureFixture) -> None:
    code, out, err = run(capsys, ['read-board', '--image', str(images['dir'] / 'before.png'),
                                  '--corners', *images['corners']])
    assert code == 0, err
    res = json.loads(out)
    assert res['status'] == 'ok'
    assert res['diagram'] == ['bbbbbbbb', 'bbbbbbbb'] + ['........'] * 4 + ['wwwwwwww'] * 2
    e4 = res['per_square']['e4']
    assert e4['reading'] == 'empty' and e4['empty'] > 0.9
    assert res['per_square']['d1']['reading'] == 'white'


def test_help_exits_0(capsys: pytest.CaptureFixture) -> None:
    assert cli.main(['--help']) == 0
    assert 'infer-move' in capsys.readouterr().out


def test_module_path_exists() -> None:
    assert Path(cli.__file__).name == 'cli.py'
