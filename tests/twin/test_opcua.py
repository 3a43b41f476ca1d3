"""The stand-in as an OPC UA server (real asyncua server and clients on loopback, real stand-in process).

Issue 20's Must-hold list: anonymous, wrong-password and untrusted-certificate sessions are
refused; a reader cannot call ApplyGains; an operator's out-of-limit gains are refused with a
status and an event and nothing is applied; a good call is applied at the next cycle boundary
and is visible in the variables; a client killed mid-session leaves the stand-in running with
the gains it applied.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytest.importorskip("asyncua")
pytestmark = pytest.mark.timeout(180)  # a hung session fails the test instead of the suite

from servotwin.cli import main  # noqa: E402
from twin.opcua_client import OpcuaError, OpcuaLink  # noqa: E402
from twin.opcua_loopback import connect_when_up, free_port, loopback_setup, pki_cert  # noqa: E402
from twin.opcua_pki import make_client_certificate  # noqa: E402
from twin.opcua_server import GainLimits, StandinServer, parse_gains  # noqa: E402
from twin.opcua_users import (UserEntry, authenticate, format_users, hash_password, read_users,  # noqa: E402
                              verify_password)
from twin.params import CascadeGains  # noqa: E402
from twin.standin import INIT_GAINS, Program  # noqa: E402
from twin.demo import start_process  # noqa: E402
from twin.store import Store  # noqa: E402

CYCLE_S = Program().cycle_s  # 2.3 s: the stand-in CLI runs the default program
READER_PW = "reader-password"


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([p for p in sys.path if p] + [env.get("PYTHONPATH", "")])
    return env


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """A real stand-in process serving OPC UA on loopback (real time, 120 s), with an operator
    (``twin``), a reader (``viewer``), a trusted and an untrusted client certificate."""
    d = tmp_path_factory.mktemp("opcua")
    lb = loopback_setup(d)
    users = read_users(lb.users)
    users["viewer"] = UserEntry("viewer", "reader", hash_password(READER_PW))
    lb.users.write_text(format_users(users), encoding="utf-8")
    make_client_certificate(d / "stranger.der", d / "stranger.pem")  # never copied into the trust list
    db = f"sqlite:///{d / 'cell.sqlite'}"
    Store(db).close()
    cmd = [sys.executable, "-m", "servotwin.cli", "standin", "--db", db, "--run-name", "cell", "--realtime",
           "--duration", "120", *lb.server_args()]
    lines: list[str] = []
    proc = start_process(cmd, on_line=lines.append)  # its output is drained (a full pipe would stall it)
    try:
        link = connect_when_up(lb, 60.0, alive=lambda: proc.poll() is None)
        link.close()
        yield {"lb": lb, "dir": d, "db": db, "proc": proc, "lines": lines}
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()


def _link(cell, **kw) -> OpcuaLink:
    lb = cell["lb"]
    args = dict(cert=lb.cert, key=lb.key, server_cert=pki_cert(lb), timeout_s=10.0)
    args.update(kw)
    return OpcuaLink(lb.url, **args)


def _wait(pred, timeout_s: float, what: str):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


def _store_events(cell, kind):
    s = Store(cell["db"])
    try:
        run = [r for r in s.runs() if r["name"] == "cell"][-1]
        return s.events(run["id"], kinds=(kind,)) if kind else s.events(run["id"])
    finally:
        s.close()


# ----------------------------------------------------------------------------- refusals
def test_an_anonymous_session_is_refused(cell):
    with pytest.raises(OpcuaError, match="BadIdentityTokenRejected"):
        _link(cell).connect()


def test_a_wrong_password_is_refused(cell):
    with pytest.raises(OpcuaError, match="BadUserAccessDenied"):
        _link(cell, user="twin", password="not-the-password").connect()
    with pytest.raises(OpcuaError, match="BadUserAccessDenied"):  # an unknown name is no different
        _link(cell, user="nobody", password=cell["lb"].password).connect()


def test_an_untrusted_client_certificate_is_refused(cell):
    d = cell["dir"]
    with pytest.raises(OpcuaError, match="BadCertificateUntrusted"):
        _link(cell, cert=d / "stranger.der", key=d / "stranger.pem", user="twin",
              password=cell["lb"].password).connect()


def test_a_reader_reads_but_cannot_call_apply_gains(cell):
    with _link(cell, user="viewer", password=READER_PW) as r:
        pid, running = r.running_gains()
        assert r.read("ControllerState")["ControllerState"] in ("starting", "running")
        ok, status = r.apply_gains(900, CascadeGains.from_list([7.0, 1800.0, 0.02, 0.7], "pi"))
        assert not ok and "BadUserAccessDenied" in status
    assert not any(int(e["payload"].get("param_id", -1)) == 900 for e in _store_events(cell, None))


# ----------------------------------------------------------------------------- ApplyGains
def test_out_of_limit_gains_are_refused_and_good_gains_apply_at_the_next_cycle_boundary(cell):
    lb = cell["lb"]
    bad = CascadeGains.from_list([7.0, 1800.0, 5.0, 0.6], "pi")     # kp_s 5 A/(rad/s) > the 1 A/(rad/s) limit
    good = CascadeGains.from_list([7.0, 1800.0, 0.03, 0.9], "pi")
    events, changes = [], []
    with _link(cell, user=lb.user, password=lb.password) as op:
        op.subscribe(["KpS"], lambda n, v: changes.append(v), publishing_ms=50,
                     on_event=lambda kind, p: events.append((kind, p)))
        before = op.running_gains()[1]
        ok, status = op.apply_gains(901, bad)
        assert not ok and status.startswith("BadOutOfRange") and "kp_s = 5" in status
        _wait(lambda: any(k == "refused" and p["ParameterSetId"] == 901 for k, p in events), 5.0, "the refused event")
        cycle_at_call = op.read("Cycle")["Cycle"]
        ok, status = op.apply_gains(902, good)
        assert ok and "next cycle boundary" in status
        applied = _wait(lambda: [p for k, p in events if k == "applied" and p["ParameterSetId"] == 902],
                        CYCLE_S + 5.0, "the applied event")[0]
        pid, running = op.running_gains()
        assert pid == 902 and running == good and before != good
        assert changes[-1] == good.speed.kp  # the subscription saw the new running kp_s
    # applied at a cycle boundary: the cycle after the one running at the call
    assert applied["Cycle"] >= cycle_at_call + 1
    done = [e["payload"] for e in _store_events(cell, "update_applied")]
    rec = next(p for p in done if p["param_id"] == 902)
    assert rec["via"] == "opcua" and rec["cycle"] == applied["Cycle"]
    # t of the boundary = whole cycles of the program (1 ns: t is rounded per MuJoCo step)
    assert math.isclose(rec["t"], rec["cycle"] * CYCLE_S, abs_tol=1e-6)
    starts = {e["payload"]["cycle"]: e["payload"]["gains"] for e in _store_events(cell, "cycle_start")}
    _wait(lambda: rec["cycle"] in {e["payload"]["cycle"] for e in _store_events(cell, "cycle_start")},
          5.0, "the cycle that runs the new gains")
    starts = {e["payload"]["cycle"]: e["payload"]["gains"] for e in _store_events(cell, "cycle_start")}
    assert starts[rec["cycle"]]["kp_s"] == good.speed.kp and starts[rec["cycle"] - 1]["kp_s"] != good.speed.kp
    # the refused call: recorded, never applied
    refused = [e["payload"] for e in _store_events(cell, "update_refused")]
    assert any(p["param_id"] == 901 and "kp_s" in p["error"] for p in refused)
    assert not any(p["param_id"] == 901 for p in done)


CLIENT = textwrap.dedent("""
    import sys, time
    from twin.opcua_client import OpcuaLink
    from twin.params import CascadeGains
    url, cert, key, scert, user, pw = sys.argv[1:7]
    link = OpcuaLink(url, cert=cert, key=key, server_cert=scert, user=user, password=pw).connect()
    seen = []
    link.subscribe(["Speed", "KpS"], lambda n, v: None, publishing_ms=50, on_event=lambda k, p: seen.append(p))
    g = CascadeGains.from_list([7.0, 1800.0, 0.025, 0.8], "pi")
    print("call", link.apply_gains(903, g), flush=True)
    while not any(p["ParameterSetId"] == 903 for p in seen):
        time.sleep(0.02)
    print("applied", flush=True)
    time.sleep(600)  # mid-session: subscribed, until killed
""")


def test_a_client_killed_mid_session_leaves_the_stand_in_running_with_its_gains(cell):
    lb = cell["lb"]
    client = subprocess.Popen([sys.executable, "-c", CLIENT, lb.url, str(lb.cert), str(lb.key), str(pki_cert(lb)),
                               lb.user, lb.password], stdout=subprocess.PIPE, text=True, env=_env())
    try:
        assert "True" in client.stdout.readline()          # the call was accepted
        assert client.stdout.readline().strip() == "applied"  # ... and applied at a cycle boundary
    finally:
        client.send_signal(signal.SIGKILL)
        client.wait(10)
    assert cell["proc"].poll() is None  # the stand-in runs on
    with _link(cell, user="viewer", password=READER_PW) as r:
        t0 = r.read("SimTime")["SimTime"]
        time.sleep(1.0)
        v = r.read("SimTime", "ControllerState")
        pid, running = r.running_gains()
    assert v["SimTime"] > t0 + 0.5 and v["ControllerState"] == "running"  # real time: ~1 s simulated per s
    assert pid == 903 and running == CascadeGains.from_list([7.0, 1800.0, 0.025, 0.8], "pi")


# ----------------------------------------------------------------------------- read-only servers
def test_without_users_or_with_insecure_read_only_there_is_no_apply_gains(tmp_path):
    lb = loopback_setup(tmp_path)
    srv = StandinServer(lb.url, lb.pki, None, gains=INIT_GAINS).start()  # no --users: read-only
    try:
        with OpcuaLink(lb.url, cert=lb.cert, key=lb.key, server_cert=pki_cert(lb)) as r:  # anonymous reader
            assert "ApplyGains" not in r.nodes and r.running_gains() == (0, INIT_GAINS)
            assert r.apply_gains(1, INIT_GAINS) == (False, "the server has no ApplyGains method (read-only server)")
    finally:
        srv.stop()
    lb2 = dataclasses.replace(lb, url=f"opc.tcp://127.0.0.1:{free_port()}/servotwin")  # same PKI, users
    srv = StandinServer(lb2.url, lb2.pki, lb2.users, insecure_read_only=True, gains=INIT_GAINS).start()
    try:
        from asyncua import ua
        from asyncua.sync import Client

        c = Client(lb2.url)
        try:
            modes = {(e.SecurityPolicyUri.split("#")[-1], e.SecurityMode.name)
                     for e in c.connect_and_get_server_endpoints()}
        finally:
            c.tloop.stop()  # the sync client's own loop thread (not a daemon: it would keep pytest from exiting)
        assert modes == {("None", "None_"), ("Basic256Sha256", "Sign"), ("Basic256Sha256", "SignAndEncrypt")}
        assert srv.method_enabled is False and "ApplyGains" not in srv.nodes and ua  # users given, still no method
    finally:
        srv.stop()


def test_the_secure_server_offers_only_basic256sha256_endpoints(cell):
    from asyncua.sync import Client

    c = Client(cell["lb"].url)
    try:
        eps = c.connect_and_get_server_endpoints()
    finally:
        c.tloop.stop()  # the sync client's own loop thread (not a daemon: it would keep pytest from exiting)
    assert {(e.SecurityPolicyUri.split("#")[-1], e.SecurityMode.name) for e in eps} == {
        ("Basic256Sha256", "Sign"), ("Basic256Sha256", "SignAndEncrypt")}
    assert all(t.TokenType.name == "UserName" for e in eps for t in e.UserIdentityTokens)  # no anonymous token


# ----------------------------------------------------------------------------- pieces
def test_password_hashes_are_salted_scrypt_and_verify():
    a, b = hash_password("correct horse"), hash_password("correct horse")
    assert a != b and a.startswith("scrypt$16384$8$1$")  # a fresh salt each time
    assert verify_password("correct horse", a) and verify_password("correct horse", b)
    assert not verify_password("correct hors", a) and not verify_password("x", "garbage")
    users = {"u": UserEntry("u", "operator", a)}
    assert authenticate(users, "u", "correct horse").role == "operator"
    assert authenticate(users, "u", None) is None and authenticate(users, None, "correct horse") is None


def test_the_users_file_round_trips_names_with_dots(tmp_path):
    f = tmp_path / "u.toml"
    users = {"cell.op": UserEntry("cell.op", "operator", hash_password("pw-12345")),
             "bob": UserEntry("bob", "reader", hash_password("pw-67890"))}
    f.write_text(format_users(users), encoding="utf-8")
    assert read_users(f) == users  # "cell.op" stays one user, not a nested table
    f.write_text('[users.eve]\nrole = "admin"\nhash = "scrypt$x"\n', encoding="utf-8")
    with pytest.raises(ValueError, match="user 'eve' needs role = one of reader, operator"):
        read_users(f)


def test_gain_limits_and_the_gains_array():
    assert GainLimits().problem(INIT_GAINS) is None
    assert "lambda_s = 1.9" in GainLimits().problem(CascadeGains.from_list([7, 1800, 1.0, 0.02, 0.6, 1.9], "fopi"))
    assert parse_gains([7, 1800, 0.02, 0.6]).kind == "pi" and parse_gains([7, 1800, 1, 0.02, 0.6, 1]).kind == "fopi"
    with pytest.raises(ValueError, match="4 .* or 6"):
        parse_gains([1, 2, 3])


def test_opcua_user_add_writes_a_hash_and_refuses_bad_input(tmp_path, capsys, monkeypatch):
    import io

    f = tmp_path / "users.toml"
    monkeypatch.setattr(sys, "stdin", io.StringIO("s3cret-password\n"))
    assert main(["opcua-user", "add", str(f), "alice", "--role", "operator", "--password-stdin"]) == 0
    u = read_users(f)["alice"]
    assert u.role == "operator" and verify_password("s3cret-password", u.hash) and "s3cret" not in f.read_text()
    assert (f.stat().st_mode & 0o777) == 0o600
    before = f.read_text()
    for argv, stdin, msg in ((["alice"], "short\n", "at least 8 characters"),
                             (["bad name"], "long-enough-pw\n", "user name 'bad name'")):
        monkeypatch.setattr(sys, "stdin", io.StringIO(stdin))
        capsys.readouterr()
        assert main(["opcua-user", "add", str(f), *argv, "--role", "reader", "--password-stdin"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0]
        assert f.read_text() == before  # nothing written
    monkeypatch.setattr(sys, "stdin", io.StringIO("x" * 10 + "\n"))
    assert main(["opcua-user", "add", str(tmp_path / "no" / "u.toml"), "bob", "--role", "reader",
                 "--password-stdin"]) == 2
    assert not (tmp_path / "no").exists()


def test_standin_opcua_options_are_checked_before_anything_starts(tmp_path, capsys):
    db = f"sqlite:///{tmp_path / 's.sqlite'}"
    (tmp_path / "afile").write_text("x")
    cases = ((["--opcua", "http://127.0.0.1:4840", "--pki", str(tmp_path / "p")], "must be an opc.tcp:// URL"),
             (["--opcua", "opc.tcp://127.0.0.1:4840/x"], "--opcua needs --pki DIR"),
             (["--users", str(tmp_path / "u.toml")], "--users needs --opcua URL"),
             (["--opcua", "opc.tcp://127.0.0.1:4840/x", "--pki", str(tmp_path / "afile")], "is a file"),
             (["--opcua", "opc.tcp://127.0.0.1:4840/x", "--pki", str(tmp_path / "p"), "--users",
               str(tmp_path / "missing.toml")], "does not exist"))
    for extra, msg in cases:
        capsys.readouterr()
        assert main(["standin", "--db", db, "--duration", "1", *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err
    assert not (tmp_path / "p").exists() and not (tmp_path / "s.sqlite").exists()


def test_opcua_cert_writes_a_client_certificate_and_never_overwrites(tmp_path, capsys):
    from twin.opcua_pki import certificate_uri

    cert, key = tmp_path / "t.der", tmp_path / "t.pem"
    assert main(["opcua-cert", "--cert", str(cert), "--key", str(key), "--uri", "urn:cell:twin"]) == 0
    assert certificate_uri(cert) == "urn:cell:twin" and (key.stat().st_mode & 0o777) == 0o600
    data = cert.read_bytes()
    capsys.readouterr()
    assert main(["opcua-cert", "--cert", str(cert), "--key", str(tmp_path / "k2.pem")]) == 2
    assert "exists" in capsys.readouterr().err and cert.read_bytes() == data and not (tmp_path / "k2.pem").exists()


# ----------------------------------------------------------------------------- the whole loop
@pytest.mark.slow
def test_demo_over_opcua_sends_every_update_through_apply_gains(tmp_path, capsys):
    import json

    out, js = tmp_path / "out", tmp_path / "demo.json"
    out.mkdir()
    argv = ["demo", "--transport", "opcua", "--out", str(out), "--json", str(js), "--cycles", "4",
            "--payload-cycle", "1", "--particles", "8", "--iterations", "5", "--match-iterations", "5"]
    assert main(argv) == 0
    doc = json.loads(js.read_text())
    assert doc["transport"] == "opcua"
    rows = {r["name"]: r for r in doc["table"]["rows"]}
    assert rows["init-IOPI"]["available"] and rows["opt-IOPI"]["available"]  # matched, tuned, sent, verified
    s = Store(doc["db_url"])
    try:
        ev = s.events(doc["run_id"])
    finally:
        s.close()
    sent = [e["payload"] for e in ev if e["kind"] == "update_sent"]
    applied = [e["payload"] for e in ev if e["kind"] == "update_applied"]
    machine = [e["payload"] for e in ev if e["kind"] == "machine_event"]
    assert sent and all(p["via"] == "opcua" and p["accepted"] for p in sent)
    assert applied and all(p["via"] == "opcua" for p in applied)
    # every applied update is one the twin sent through ApplyGains, and the twin saw its event
    assert {p["param_id"] for p in applied} <= {p["param_id"] for p in sent}
    assert {p["param_id"] for p in applied} <= {p["ParameterSetId"] for p in machine if p["kind"] == "applied"}
    assert any(e["kind"] == "verified_on_physical" for e in ev)  # the same gate as over the store
    assert "gains go only through ApplyGains" in capsys.readouterr().out


def test_twin_source_options_are_checked_and_a_refused_link_is_one_line(tmp_path, capsys, monkeypatch):
    import io

    lb = loopback_setup(tmp_path)
    db = f"sqlite:///{tmp_path / 't.sqlite'}"
    nobody = f"opc.tcp://127.0.0.1:{free_port()}/servotwin"  # no server listens there
    cases = ((["--cert", str(lb.cert)], "--cert needs --source"),
             (["--source", lb.url], "--source needs --cert and --key"),
             (["--source", "http://x", "--cert", str(lb.cert), "--key", str(lb.key)], "must be an opc.tcp:// URL"),
             (["--source", lb.url, "--cert", str(tmp_path / "none.der"), "--key", str(lb.key)], "is not a file"),
             (["--source", nobody, "--cert", str(lb.cert), "--key", str(lb.key), "--user", "twin",
               "--password-stdin"], "OPC UA " + nobody))
    for extra, msg in cases:
        monkeypatch.setattr(sys, "stdin", io.StringIO("pw\n"))
        capsys.readouterr()
        assert main(["twin", "--db", db, "--timeout", "1", *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err


NO_ASYNCUA = textwrap.dedent("""
    import sys
    sys.modules["asyncua"] = None  # as if the [opcua] extra were not installed: importing it raises ImportError
    import tuning.demo, tuning.loop, tuning.twin_cli, twin.standin, twin.standin_cli, twin.opcua_server, twin.opcua_client
    from servotwin.cli import main
    sys.exit(main(sys.argv[1:]))
""")


@pytest.mark.parametrize("argv, msg", [
    (["standin", "--db", "sqlite:///{d}/s.sqlite", "--opcua", "opc.tcp://127.0.0.1:4840/x", "--pki", "{d}/p"],
     "--opcua needs the asyncua library: pip install -e"),
    (["demo", "--out", "{d}", "--transport", "opcua"], "--transport opcua needs the asyncua library: pip install -e"),
])
def test_the_base_install_runs_without_asyncua_and_says_what_to_install(tmp_path, argv, msg):
    argv = [a.format(d=tmp_path) for a in argv]
    r = subprocess.run([sys.executable, "-c", NO_ASYNCUA, *argv], capture_output=True, text=True, env=_env(),
                       timeout=120)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and msg in err[0] and '".[opcua]"' in err[0], r.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_the_monitors_send_gains_goes_only_through_apply_gains(tmp_path):
    from twin.errors import DataError
    from viewer.monitor.actions import ActionState, send_action

    lb = loopback_setup(tmp_path)
    srv = StandinServer(lb.url, lb.pki, lb.users, gains=INIT_GAINS).start()
    store = Store(f"sqlite:///{tmp_path / 'm.sqlite'}")
    try:
        run = store.create_run("m", "live")
        with connect_when_up(lb, 30.0) as link:
            good = CascadeGains.from_list([7.0, 1800.0, 0.02, 0.7], "pi")
            msg = send_action(store, ActionState(gains=good, run_id=run), link)(lambda *a: None)
            assert "ApplyGains" in msg and "accepted" in msg
            pending, _ = srv.take_pending()
            assert pending.gains == good and pending.param_id == store.events(run)[-1]["payload"]["param_id"]
            with pytest.raises(DataError, match="not accepted by the machine: BadOutOfRange"):
                send_action(store, ActionState(gains=CascadeGains.from_list([500.0, 1800.0, 0.02, 0.7], "pi"),
                                               run_id=run), link)(lambda *a: None)
        sent = [e["payload"] for e in store.events(run, kinds=("update_sent",))]
        assert [(p["via"], p["accepted"]) for p in sent] == [("opcua", True), ("opcua", False)]
    finally:
        store.close()
        srv.stop()
