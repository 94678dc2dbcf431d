"""The graph over two network namespaces: faults injected mid-move, what the robot did.

A shortened `delta twohost` (twohost.SHORT_FAULTS: the link cut for 50 ms, the controller
SIGKILLed), each on a fresh graph: host A runs servo_board_emulator, the relay and
hardware_bridge, host B impedance_controller and trajectory_generator, a recorder on
each. Asserted for each fault, from the server's own samples and the two bags: the fault
struck a driven move; the drives reached the safe state within a few samples with zero
torque; nothing drove again before the operator armed anew; the robot drove again after
the operator's actions, which include a new `delta arm`; both recorders' files are
complete; the far recorder lost little of what was sent while the link was up. The test
makes its own namespaces and veth pair (traffic only to their addresses and loopback)
and removes them at its end, also when it fails. Skipped only where namespaces cannot be
made (not root, no CAP_NET_ADMIN).

What sinking in the safe state costs (the arm falls while the drives are armed and
torque-free: no holding brake then) is measured and printed, not asserted here: the
brakes are another change's.
"""

import os
from pathlib import Path
from typing import Any, Iterator

from harness import reaped
import pytest

from delta_bringup import netns, twohost

pytestmark = pytest.mark.ros

MAX_SAMPLES_TO_SAFE = 30
"""The server's watchdog is 3 samples; the rest is the time `ip` or a kill takes to act."""
MAX_LINK_UP_LOSS = 0.05
"""Best-effort 1.1 kHz topics on a loaded 2-core machine: a few per mille are lost."""


def _ours() -> list[str]:
    mine = f'{netns.PREFIX}{os.getpid()}n'
    return [n for n in netns.list_namespaces() if n.startswith(mine)]


@pytest.fixture(scope='module')
def results(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """Run the short fault list once; remove every namespace of this process afterwards."""
    ok, why = netns.can_create_namespaces()
    if not ok:
        pytest.skip(why)
    out = tmp_path_factory.mktemp('twohost')
    try:
        runs = twohost.run_faults(twohost.SHORT_FAULTS, Path(out))
        print(twohost.markdown_table(runs))
        yield {r['fault']: r for r in runs}
    finally:
        for name in _ours():  # run_faults removes them; this is the belt to its braces
            netns.remove_namespace(name)
        assert _ours() == []


@pytest.mark.parametrize('fault', twohost.SHORT_FAULTS)
def test_fault_ends_in_the_safe_state_and_needs_a_new_arm(results: dict[str, Any],
                                                          fault: str) -> None:
    r = results[fault]
    assert 'error' not in r, r.get('error')
    assert r['driving_at_fault'], 'the fault did not strike a driven move'
    assert r['speed_at_fault_mm_s'] > 10.0, r  # mid-move, not at rest
    assert r['samples_to_safe'] is not None, r['safe_state']
    assert r['samples_to_safe'] <= MAX_SAMPLES_TO_SAFE, r
    assert r['max_torque_in_safe_state'] == 0.0
    assert not r['resumed_without_arm'], (
        f"drove {r['driven_samples_after_safe']} samples after the safe state with no new arm")
    assert r.get('driven_after_restart_before_arm', 0) in (0, None)
    assert r['recovered'], r['notes']
    assert r['operator_actions'][-1] == 'delta arm', r['operator_actions']
    print(f"{fault}: {r['samples_to_safe']} samples to the safe state, then the arm moved "
          f"{r['motion_after_safe_z_mm']} mm in z; operator: {r['operator_actions']}")


def test_link_cut_latches_the_controller(results: dict[str, Any]) -> None:
    """A 50 ms cut is 55 samples lost at the controller: a latched error, reset needed."""
    r = results['link_cut_50ms']
    assert r['operator_actions'] == ['delta reset', 'delta arm'], r['operator_actions']
    assert any('error is latched' in n for n in r['notes']), r['notes']


@pytest.mark.parametrize('fault', twohost.SHORT_FAULTS)
def test_recorders_keep_what_they_received(results: dict[str, Any], fault: str) -> None:
    r = results[fault]
    for host, check in r['bags'].items():
        assert check['complete'], f'host {host}: {check["problems"]}'
        assert check['messages'] > 1000, check
    for topic, loss in r['recorder_loss'].items():
        assert loss['sent_link_up'] > 0, topic
        assert loss['lost_link_up'] <= MAX_LINK_UP_LOSS * loss['sent_link_up'], (topic, loss)


def test_no_namespace_is_left() -> None:
    """Runs after the module's runs (pytest keeps file order); none of ours remains."""
    if netns.can_create_namespaces()[0]:
        assert _ours() == []


def _our_processes(marker: str) -> list[str]:
    """Return the command lines of running processes that mention `marker`."""
    out = []
    for pid in filter(str.isdigit, os.listdir('/proc')):
        try:
            with open(f'/proc/{pid}/cmdline', 'rb') as fh:
                cmd = fh.read().replace(b'\0', b' ').decode(errors='replace')
        except OSError:
            continue
        if marker in cmd:
            out.append(f'{pid}: {cmd}')
    return out


def test_a_failed_run_leaves_no_namespace_and_no_process(tmp_path: Path) -> None:
    """The emulator refuses its options: the fault is not measured, everything is removed."""
    ok, why = netns.can_create_namespaces()
    if not ok:
        pytest.skip(why)
    link = twohost.LinkOptions(emulator_args=('--no-such-option',))
    runs = twohost.run_faults(['controller_kill'], tmp_path, link)
    assert len(runs) == 1 and 'the emulator' in runs[0]['error'], runs
    assert _ours() == []
    assert _our_processes(str(tmp_path)) == []


def test_sigterm_stops_delta_twohost_and_removes_its_namespaces(tmp_path: Path) -> None:
    import signal
    import subprocess
    import time

    ok, why = netns.can_create_namespaces()
    if not ok:
        pytest.skip(why)
    proc = subprocess.Popen(['delta', 'twohost', 'link_cut_50ms', '--out', str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    prefix = f'{netns.PREFIX}{proc.pid}n'
    with reaped(proc):
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not (tmp_path / 'link_cut_50ms').is_dir():
            time.sleep(0.1)
        time.sleep(2.0)  # nodes are starting in the namespaces
        assert any(n.startswith(prefix) for n in netns.list_namespaces())
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60.0)
    assert proc.returncode == 130, out
    assert 'stopped (SIGTERM); namespaces removed' in out
    assert [n for n in netns.list_namespaces() if n.startswith(prefix)] == []
    assert _our_processes(str(tmp_path)) == []
