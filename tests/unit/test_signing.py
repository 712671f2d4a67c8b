"""MAVLink 2 signing: key files, the receive-side check (every rejection reason), config rules."""

import os
import stat

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.config import MissionConfig, validate
from swarm_ctl.errors import ConfigError
from swarm_ctl.wire.signing import (
    SignatureCheck,
    derive_key,
    enable_signing,
    generate_key,
    key_id,
    load_key,
    read_key_env,
    read_key_file,
    refresh_timestamp,
    signing_timestamp,
    write_key_file,
)

KEY = bytes(range(32))
ONE = [{"url": "udpin://127.0.0.1:24540", "system_id": 1}]


def _frames(key, sysid=2, link_id=2, n=1, ts=None, comp=191):
    """n signed GLOBAL_POSITION_INT frames from (sysid, comp), parsed back by a key-less parser."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=comp)
    if key is not None:
        enable_signing(mav, key, link_id)
        if ts is not None:
            mav.signing.timestamp = ts
        else:
            refresh_timestamp(mav)
    parser = mavlink2.MAVLink(None)
    out = []
    for i in range(n):
        buf = mavlink2.MAVLink_global_position_int_message(i, 1, 2, 3, 4, 0, 0, 0, 0).pack(mav)
        mav.seq = (mav.seq + 1) % 256
        out += parser.parse_buffer(buf)
    return out


def test_keygen_writes_owner_only_hex_and_refuses_to_overwrite(tmp_path):
    p = tmp_path / "bus.key"
    key = write_key_file(p)
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    assert p.read_text().strip() == key.hex() and len(key) == 32
    assert read_key_file(p) == key
    with pytest.raises(FileExistsError):
        write_key_file(p)
    os.chmod(p, 0o644)
    key2 = write_key_file(p, force=True)  # --force also tightens the mode
    assert key2 != key and stat.S_IMODE(p.stat().st_mode) == 0o600


def test_key_file_refused_when_others_can_read_it_and_errors_never_show_the_key(tmp_path):
    p = tmp_path / "k"
    p.write_text(KEY.hex())
    os.chmod(p, 0o640)
    with pytest.raises(ConfigError, match="chmod 600"):
        read_key_file(p)
    os.chmod(p, 0o600)
    assert read_key_file(p) == KEY
    secret = "ab" * 31 + "zz"  # wrong: not hex
    p.write_text(secret)
    with pytest.raises(ConfigError) as exc:
        read_key_file(p)
    assert secret not in str(exc.value) and "64 hex digits" in str(exc.value)
    with pytest.raises(ConfigError, match="not found"):
        read_key_file(tmp_path / "missing")


def test_key_from_environment_variable():
    assert read_key_env("K", environ={"K": KEY.hex()}) == KEY
    with pytest.raises(ConfigError, match="K is not set"):
        read_key_env("K", environ={})
    with pytest.raises(ConfigError) as exc:
        read_key_env("K", environ={"K": "00" * 16})
    assert "00" * 16 not in str(exc.value)
    assert load_key(None, None) is None


def test_key_id_and_derived_keys_are_distinct_and_do_not_reveal_the_key():
    k = generate_key()
    assert len(key_id(k)) == 8 and key_id(k) not in k.hex()
    assert derive_key(k, "vehicle link 1") != derive_key(k, "vehicle link 2") != k
    assert len(derive_key(k, "x")) == 32


def test_check_accepts_signed_in_order_and_names_every_rejection():
    chk = SignatureCheck(KEY, window_s=5.0, expected_link_id=lambda s, _c: s)
    good = _frames(KEY, n=3)
    assert [chk.check(m) for m in good] == [None, None, None]
    assert chk.check(good[1]) == "replay"                      # recorded and re-sent
    assert chk.check(_frames(None)[0]) == "unsigned"
    assert chk.check(_frames(bytes(32))[0]) == "bad signature"  # another (foreign) key
    assert chk.check(_frames(KEY, link_id=7)[0]) == "link id"   # link id = system id on the bus
    old = _frames(KEY, ts=signing_timestamp() - 10 * 100_000)[0]
    assert chk.check(old) == "outside window"
    future = _frames(KEY, ts=signing_timestamp() + 10 * 100_000)[0]
    assert chk.check(future) == "outside window"


def test_tampered_frame_is_a_bad_signature():
    m = _frames(KEY)[0]
    buf = bytearray(m.get_msgbuf())
    buf[12] ^= 0x01  # one payload bit
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    # pymavlink's CRC catches it first unless the CRC is recomputed too: redo CRC, keep the signature
    from pymavlink.generator.mavcrc import x25crc
    crc = x25crc(bytes(buf[1:-15]))
    crc.accumulate(bytes([mavlink2.MAVLink_global_position_int_message.crc_extra]))
    buf[-15:-13] = crc.crc.to_bytes(2, "little")
    back = parser.parse_buffer(bytes(buf))[0]
    assert back.get_type() == "GLOBAL_POSITION_INT"
    assert SignatureCheck(KEY).check(back) == "bad signature"


def test_forged_future_timestamp_does_not_lock_out_the_real_sender():
    """A wrongly signed frame must not move the stream's newest timestamp (pymavlink's own check
    does, before comparing signatures): the genuine sender's next frame is still accepted."""
    chk = SignatureCheck(KEY, window_s=None)
    forged = _frames(bytes(32), ts=2**48 - 10)[0]
    assert chk.check(forged) == "bad signature"
    assert chk.check(_frames(KEY)[0]) is None


def test_config_never_takes_the_key_inline_and_link_signing_needs_it():
    with pytest.raises(ConfigError, match="never goes in the mission file") as exc:
        validate(MissionConfig, {"vehicles": ONE, "bus": {"signing": {"key": KEY.hex()}}})
    assert KEY.hex() not in str(exc.value)
    with pytest.raises(ConfigError, match="not both"):
        validate(MissionConfig, {"vehicles": ONE, "bus": {"signing": {"key_file": "a", "key_env": "B"}}})
    with pytest.raises(ConfigError, match="link_signing"):
        validate(MissionConfig, {"vehicles": ONE, "link_signing": "required"})
    cfg = validate(MissionConfig, {"vehicles": ONE, "link_signing": "required",
                                   "bus": {"signing": {"key_env": "SWARM_KEY"}}})
    assert cfg.bus.signing.enabled and cfg.bus.signing.replay_window_s == 5.0
    assert not validate(MissionConfig, {"vehicles": ONE}).bus.signing.enabled


def test_mission_file_key_path_is_relative_to_the_mission_file(tmp_path, monkeypatch):
    import argparse

    from swarm_ctl.agent.cli_mission import load_mission_config

    (tmp_path / "m").mkdir()
    write_key_file(tmp_path / "m" / "bus.key")
    cfg_path = tmp_path / "m" / "mission.yaml"
    cfg_path.write_text("vehicles:\n  - {url: 'udpin://127.0.0.1:24540', system_id: 1}\n"
                        "bus: {signing: {key_file: bus.key}}\n")
    monkeypatch.chdir(tmp_path)  # elsewhere: the path still resolves next to the mission file
    args = argparse.Namespace(config=cfg_path, vehicles=None, base_port=14540, log_dir=None, runtime_dir=None,
                              link=None, bus_port=None, bus_group=None, bus_key_file=None, bus_key_env=None,
                              link_signing=None, host="127.0.0.1")
    cfg = load_mission_config(args)
    assert cfg.bus.signing.key_file == str(tmp_path / "m" / "bus.key")
    assert load_key(cfg.bus.signing.key_file, None) == read_key_file(tmp_path / "m" / "bus.key")
