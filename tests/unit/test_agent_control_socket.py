"""Runtime dir, locks, PID file and the control-socket protocol (real Unix socket in tmp)."""

import asyncio

import pytest

from swarm_ctl.agent.control_socket import (
    ControlServer,
    MissionLock,
    MissionPaths,
    MissionRunning,
    NoMission,
    endpoint_key,
    read_pid,
    request,
    runtime_dir,
)


def test_runtime_dir_precedence(tmp_path, monkeypatch):
    monkeypatch.setenv("SWARM_CTL_RUNTIME_DIR", str(tmp_path / "env"))
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "xdg"))
    assert runtime_dir(tmp_path / "flag") == tmp_path / "flag"
    assert runtime_dir() == tmp_path / "env"
    monkeypatch.delenv("SWARM_CTL_RUNTIME_DIR")
    assert runtime_dir() == tmp_path / "xdg" / "swarm-ctl"
    assert (tmp_path / "xdg" / "swarm-ctl").stat().st_mode & 0o777 == 0o700


def test_endpoint_keys_clash_on_udpin_port():
    assert endpoint_key("udpin://0.0.0.0:14540") == endpoint_key("udpin://127.0.0.1:14540")
    assert endpoint_key("udpout://10.0.0.2:14540") != endpoint_key("udpout://10.0.0.3:14540")


def test_locks_pid_and_release(tmp_path):
    paths = MissionPaths(tmp_path, "a")
    assert read_pid(paths) is None
    lock = MissionLock(paths, ["udpin://0.0.0.0:30001"]).acquire()
    import os
    assert read_pid(paths) == os.getpid()
    with pytest.raises(MissionRunning, match="endpoint udpin://127.0.0.1:30001"):
        MissionLock(MissionPaths(tmp_path, "b"), ["udpin://127.0.0.1:30001"]).acquire()
    with pytest.raises(MissionRunning, match="mission name 'a'"):
        MissionLock(paths, []).acquire()
    lock.release()
    assert read_pid(paths) is None
    MissionLock(MissionPaths(tmp_path, "b"), ["udpin://127.0.0.1:30001"]).acquire().release()
    with pytest.raises(Exception, match="mission name"):
        MissionPaths(tmp_path, "../x")


def test_control_socket_roundtrip_and_errors(tmp_path):
    async def main():
        async def handler(req):
            return {"ok": True, "echo": req["cmd"]}

        path = tmp_path / "m.sock"
        with pytest.raises(NoMission):
            await request(path, {"cmd": "status"}, 1.0)
        server = await ControlServer(path, handler).start()
        try:
            assert await request(path, {"cmd": "status"}, 2.0) == {"ok": True, "echo": "status"}
            reader, writer = await asyncio.open_unix_connection(str(path))
            writer.write(b"not json\n")
            await writer.drain()
            line = await reader.readline()
            writer.close()
            assert b"bad request" in line
        finally:
            await server.close()
        assert not path.exists()

    asyncio.run(main())


def test_local_surfaces_are_owner_only(tmp_path):
    """Runtime dir 0700 (a looser existing one is tightened; a symlink refused), PID file, locks
    and the control socket 0600 — nobody else on the machine can read the PID or stop the mission."""
    import os
    import stat

    from swarm_ctl.agent.control_socket import MissionError

    d = tmp_path / "rt"
    d.mkdir(mode=0o755)
    os.chmod(d, 0o755)
    assert stat.S_IMODE(runtime_dir(d).stat().st_mode) == 0o700
    (tmp_path / "link").symlink_to(d)
    with pytest.raises(MissionError, match="not a directory"):
        runtime_dir(tmp_path / "link")
    paths = MissionPaths(d, "perm")
    lock = MissionLock(paths, ["udpin://127.0.0.1:30002"]).acquire()

    async def serve():
        async def handler(req):
            return {"ok": True}

        server = await ControlServer(paths.sock, handler).start()
        try:
            return stat.S_IMODE(paths.sock.stat().st_mode)
        finally:
            await server.close()

    try:
        assert asyncio.run(serve()) == 0o600
        for p in (paths.pid, paths.lock, paths.endpoint_lock("udpin://127.0.0.1:30002")):
            assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    finally:
        lock.release()
