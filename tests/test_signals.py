"""How a job stops: SIGTERM raised as a Ctrl-C is, and sections a stop waits for (the runs',
trainings' and renders' own stops are tested with them)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from a2do_slam.signals import stops_deferred


def test_sigterm_raises_terminated_once_and_leaves_forked_workers_to_their_default_end():
    code = """
import multiprocessing, os, signal, time
from a2do_slam.errors import Terminated
from a2do_slam.signals import raise_on_sigterm, stopped_by
raise_on_sigterm()
def worker():
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(5)
child = multiprocessing.get_context("fork").Process(target=worker)
child.start()
child.join()
print("child", child.exitcode, flush=True)
try:
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(5)
except Terminated as err:
    print("caught:", stopped_by(err), flush=True)
os.kill(os.getpid(), signal.SIGTERM)
time.sleep(5)
print("still here", flush=True)
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    # The forked child ends by the signal (no Terminated raised in it, no traceback); the process
    # raises Terminated once, and the second SIGTERM ends it.
    assert proc.stdout.splitlines() == ["child -15", "caught: terminated (SIGTERM)"], proc.stdout + proc.stderr
    assert proc.returncode == -signal.SIGTERM and "Traceback" not in proc.stderr


def test_a_ctrl_c_inside_a_deferred_section_takes_effect_as_it_ends():
    # (a test run in the background inherits SIGINT ignored: Ctrl-C's handler set for the test)
    outside = signal.signal(signal.SIGINT, signal.default_int_handler)
    done = []
    try:
        with pytest.raises(KeyboardInterrupt):
            with stops_deferred():
                os.kill(os.getpid(), signal.SIGINT)
                done.append("the section's last line")
        assert done == ["the section's last line"]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # as it was
        with stops_deferred():  # nothing arrives: nothing raised
            done.append("again")
        assert done[-1] == "again"
    finally:
        signal.signal(signal.SIGINT, outside)


def test_a_kill_of_a_command_without_its_own_stop_exits_143():
    code = """
import sys, time
from a2do_slam import cli

@cli.app.command("wait-for-test")
def wait_for_test() -> None:
    print("waiting", flush=True)
    time.sleep(60)

sys.argv = ["a2do-slam", "wait-for-test"]
cli.main()
"""
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "waiting\n"
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in stderr, stderr
