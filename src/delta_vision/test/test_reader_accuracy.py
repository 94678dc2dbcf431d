"""A quick version of the accuracy benchmark (delta_vision.bench_reader): 100 game positions.

Rendered with the benchmark's perturbations and camera settings, read with and without the
before image: no wrong move may ever be read, nor a move on a tampered board. The right
rates are regression guards (the full benchmark's are higher: see the README).
"""

from delta_vision import bench_reader


def test_no_wrong_move_and_a_high_right_rate_on_100_positions() -> None:
    cases = bench_reader.choose_cases(100, seed=7, special=3, tampered=12)
    summary = bench_reader.summarize(bench_reader.evaluate(cases, progress=False))
    for mode in ('before', 'after_only'):
        m = summary[mode]
        assert m['wrong_applied'] == 0, (mode, m['wrong_cases'])
        assert m['tampered']['move_applied'] == 0, (mode, m['tampered'])
    assert summary['before']['uniform_sample']['right_pct'] >= 97.0, summary['before']
    assert summary['after_only']['uniform_sample']['right_pct'] >= 85.0, summary['after_only']


def test_the_hard_setting_is_drawn_apart_and_counted_apart() -> None:
    plain = bench_reader.choose_cases(20, seed=7, special=0, tampered=2)
    both = bench_reader.choose_cases(20, seed=7, special=0, tampered=2, hard=3, hard_tampered=2)
    assert both[:len(plain)] == plain            # the other cases stay those of the seed
    hard = both[len(plain):]
    assert [c.setting for c in hard] == [bench_reader.HARD_SETTING] * 5
    assert [bool(c.tamper) for c in hard] == [False] * 3 + [True] * 2

    def rec(case: bench_reader.Case, status: str, move: str | None) -> dict:
        return {'case': case.index, 'mode': 'after_only', 'kind': case.kind, 'extra': False,
                'setting': case.setting, 'truth': case.move, 'tamper': case.tamper,
                'status': status, 'move': move, 'ms': 1.0, 'width': 640, 'height': 480}

    records = [rec(c, 'ok', c.move) for c in plain if not c.tamper]
    records += [rec(c, 'illegal', None) for c in plain if c.tamper]
    records += [rec(hard[0], 'ok', hard[0].move), rec(hard[1], 'ok', 'a1a2'),
                rec(hard[2], 'ambiguous', None), rec(hard[3], 'ok', 'a1a2'),
                rec(hard[4], 'no_change', None)]
    m = bench_reader.summarize(records)['after_only']
    assert (m['n'], m['right'], m['wrong_applied']) == (20, 20, 0)
    assert m['tampered']['move_applied'] == 0
    h = m['hard']
    assert (h['n'], h['right'], h['wrong_applied']) == (3, 1, 1)
    assert h['abstained'] == {'ambiguous': 1}
    assert h['tampered']['move_applied'] == 1 and h['tampered']['n'] == 2
