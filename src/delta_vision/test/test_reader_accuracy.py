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
