"""dino up is built from the table of services: every field reachable, with its own default."""
import dataclasses
import subprocess
import sys
import time

import pytest

from cli.main import _parser
from cli.presets import PRESETS
from cli.services import SERVICES
from cli import up
from cli.up import OWN, START_S, Child, UpSettings, up_settings


@pytest.fixture(autouse=True)
def _no_dino_env(monkeypatch):
    import os
    for name in [n for n in os.environ if n.startswith("DINO_")]:
        monkeypatch.delenv(name)


def _up(*argv):
    argv = ["up", *argv]
    parser, up = _parser(argv)
    return up_settings(parser.parse_args(argv), up)


def test_every_service_field_is_reachable_with_its_own_default():
    up, services = _up("--actors", "2", "--run", "r")
    assert set(services) == {"router", "replay", "learner", "actor-0", "actor-1"}
    for name, settings in services.items():
        own = type(settings)()
        for f in dataclasses.fields(settings):
            if f.name not in OWN:
                assert getattr(settings, f.name) == getattr(own, f.name), (name, f.name)
    assert services["actor-1"].id == "actor-1" and services["learner"].run == "r"


def test_each_service_field_has_a_flag_of_dino_up():
    given = {bool: ("true", True), int: ("3", 3), float: ("0.5", 0.5)}
    for name in ("replay", "learner", "actor"):
        for f in dataclasses.fields(SERVICES[name].settings):
            kind = type(getattr(SERVICES[name].settings(), f.name))
            if f.name in OWN or kind not in given or f.name == "n_actions":
                continue  # dino up's own, or a choice: checked below
            text, value = given[kind]
            _, services = _up(f"--{f.name.replace('_', '-')}", text)
            assert getattr(services["actor-0" if name == "actor" else name], f.name) == value, f.name
    _, services = _up("--n-actions", "3", "--algo", "ddqn", "--transport", "selenium")
    assert services["learner"].n_actions == services["actor-0"].n_actions == 3
    assert services["learner"].algo == "ddqn" and services["actor-0"].transport == "selenium"


def test_up_flags_never_clash_with_its_own():
    up_fields = {f.name for f in dataclasses.fields(UpSettings)}
    assert up_fields <= set(OWN) | {"actors", "duration_s"}


def test_presets_name_real_fields_and_flags_override_them():
    fields = {f.name for name in ("replay", "learner", "actor")
              for f in dataclasses.fields(SERVICES[name].settings)}
    for preset in PRESETS.values():
        assert set(preset) <= fields
    _, paper = _up("--preset", "paper")
    assert paper["learner"].n_actions == 2 and paper["learner"].batch_size == 16
    # The architecture is one flag of both: actors refuse another network's weights.
    assert paper["learner"].dueling is paper["actor-0"].dueling is False
    _, plain = _up("--dueling", "false")
    assert plain["learner"].dueling is plain["actor-0"].dueling is False
    _, mixed = _up("--preset", "paper", "--batch-size", "64")
    assert mixed["learner"].batch_size == 64 and mixed["learner"].lr == PRESETS["paper"]["lr"]


def test_seeds_reach_every_service():
    _, services = _up("--seed", "3", "--actors", "2")
    assert services["learner"].seed == services["replay"].seed == 3
    assert (services["actor-0"].seed, services["actor-1"].seed) == (3000, 3001)


def test_only_a_service_own_early_error_stops_the_run():
    child = Child("actor-0", "actor", SERVICES["actor"].settings())
    child.started = 100.0
    soon, later = 100.0 + START_S / 2, 100.0 + START_S + 1
    assert child.failed_to_start(1, soon)  # its own error: a bad flag, no browser
    assert not child.failed_to_start(-9, soon)  # kill -9 or the OOM killer: restart it
    assert not child.failed_to_start(1, later)
    child.schedule_restart(soon)
    assert child.restart_at == soon + 1.0 and child.restarts == 1
    assert not child.failed_to_start(1, soon)  # after a restart, errors are faults like any other


def test_a_stop_gives_a_replay_the_time_to_write_its_snapshot(monkeypatch):
    """SIGTERM to all; a replay that takes longer than the others' grace to write its
    snapshot is waited for, a service that ignores SIGTERM is killed after its grace."""
    monkeypatch.setattr(up, "STOP_GRACE_S", 1.0)
    monkeypatch.setattr(up, "REPLAY_STOP_GRACE_S", 6.0)
    slow_snapshot = ("import signal, sys, time; signal.signal(signal.SIGTERM, lambda *a: "
                     "(time.sleep(2), sys.exit(0))); print('up', flush=True); time.sleep(60)")
    deaf = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('up', flush=True); time.sleep(60)"
    children = []
    for name, code in (("replay-0", slow_snapshot), ("actor-0", deaf)):
        child = Child(name, "-", None)
        child.proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                                      text=True, start_new_session=True)
        assert child.proc.stdout.readline() == "up\n"  # its handler is set
        children.append(child)
    started = time.monotonic()
    up.stop_all(children)
    assert children[0].proc.returncode == 0, "the replay was killed while it wrote"
    assert children[1].proc.returncode == -9
    assert 2 <= time.monotonic() - started < 6


def test_a_flag_that_services_share_gives_each_service_doc_where_they_differ(capsys):
    with pytest.raises(SystemExit):
        _up("--help")
    help_text = " ".join(capsys.readouterr().out.split())
    start = help_text.rindex("--shm-mb SHM_MB")  # its help, after the usage line
    shm = help_text[start:help_text.index("env DINO_SHM_MB", start)]
    # Each service sends its own large messages through shared memory.
    for service, messages in (("replay", "batches"), ("learner", "weights"), ("actor", "chunks")):
        assert f"{service}: MB of shared memory that this service's large messages " \
               f"({messages})" in shm
    assert help_text.count("--shm-mb SHM_MB") == 2  # in the usage line and once below
