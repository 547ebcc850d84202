"""The RSI driver against the controller variants it meets (issue 13, "Interoperability").

The message rules one by one, then the driver against each variant the emulator plays, in
lock-step (so no assertion depends on thread scheduling), each with a lost reply mid-motion.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from rsi_fixtures import CYCLE, feed, lockstep_pair, smooth_motion

from ttdrake.hardware.rsi_emulator import RSI_START_Q
from ttdrake.hardware.rsi_guard import GuardConfig
from ttdrake.hardware.rsi_messages import RsiMessageError, parse_rob

XML = np.deg2rad(2e-4)
README = Path(__file__).resolve().parents[2] / "README.md"
ROB = (
    b'<Rob Type="KUKA"><AIPos A1="1.0" A2="2.0" A3="3.0" A4="4.0" A5="5.0" A6="6.0"/>'
    b'<ASPos A1="1.5" A2="2.0" A3="3.0" A4="4.0" A5="5.0" A6="6.0"/>'
    b'<EStr>ready</EStr><Delay D="2"/><IPOC>4711</IPOC></Rob>'
)


# --------------------------------------------------------------------------- the messages


def test_the_type_attribute_may_be_spelled_TYPE_but_not_twice() -> None:
    msg = parse_rob(ROB.replace(b'Type="KUKA"', b'TYPE="KUKA"'))
    assert msg.ipoc == 4711 and msg.type_attribute == "TYPE" and msg.robot_type == "KUKA"
    assert parse_rob(ROB).type_attribute == "Type"
    for bad in (b'Type="KUKA" TYPE="KUKA"', b'type="KUKA"'):
        with pytest.raises(RsiMessageError) as err:
            parse_rob(ROB.replace(b'Type="KUKA"', bad))
        assert err.value.reason == "bad_attributes"


def test_character_references_are_accepted_where_the_driver_does_not_read() -> None:
    for ref in (b"a &amp; b", b"&lt;ok&gt;", b"&#38;&#x26;", b"&quot;&apos;"):
        assert parse_rob(ROB.replace(b"ready", ref)).ipoc == 4711
    refused = [
        (ROB.replace(b'A1="1.0"', b'A1="1&#46;0"'), "forbidden_markup"),  # in a field read
        (ROB.replace(b"4711", b"47&#49;1"), "forbidden_markup"),
        (ROB.replace(b"ready", b"&undefined;"), "malformed"),  # no entity is ever declared
        (b'<!DOCTYPE r [<!ENTITY e "x">]>' + ROB.replace(b"ready", b"&e;"), "forbidden_markup"),
        (ROB.replace(b"<EStr>", b"<!-- c --><EStr>"), "forbidden_markup"),
    ]
    for data, reason in refused:
        with pytest.raises(RsiMessageError) as err:
            parse_rob(data)
        assert err.value.reason == reason, data


def test_an_empty_delay_reads_as_zero_and_aspos_is_optional() -> None:
    assert parse_rob(ROB.replace(b'D="2"', b'D=""')).delay == 0  # the manual's template
    assert parse_rob(ROB.replace(b'<Delay D="2"/>', b"")).delay == 0
    no_aspos = re.sub(rb"<ASPos [^>]*/>", b"", ROB)
    msg = parse_rob(no_aspos)
    assert msg.q_setpoint is None
    np.testing.assert_allclose(np.rad2deg(msg.q_actual), [1, 2, 3, 4, 5, 6])
    with pytest.raises(RsiMessageError) as err:
        parse_rob(re.sub(rb"<AIPos [^>]*/>", b"", ROB))
    assert err.value.reason == "missing_field"  # AIPos and IPOC are what the driver needs


def test_the_readme_receive_snippet_corrects_all_six_axes() -> None:
    """A literal copy of the README's Ethernet configuration must correct every axis (it used
    to list AK.A1 only, A2..A6 in a comment), hold the last value, and keep Stop on 7."""
    blocks = re.findall(r"```xml\n(.*?)```", README.read_text(), flags=re.S)
    config = next(b for b in blocks if "<RECEIVE>" in b)
    root = ET.fromstring(config)
    receive = root.findall("./RECEIVE/ELEMENTS/ELEMENT")
    tags = {e.get("TAG"): e for e in receive}
    for i in range(1, 7):
        elem = tags[f"AK.A{i}"]
        assert (elem.get("INDX"), elem.get("HOLDON"), elem.get("TYPE")) == (str(i), "1", "DOUBLE")
    assert tags["Stop"].get("INDX") == "7" and len(receive) == 7
    assert root.find("./CONFIG/SENTYPE").text == "ImFree"


# ------------------------------------------------------------- the driver against variants

#: Each a controller variant seen on some controller, RSI configuration or public simulator.
VARIANTS = {
    "default": {},
    "type_spelled_TYPE": {"type_attribute": "TYPE"},
    "no_aspos": {"send_aspos": False},
    "cumulative_delay": {"delay_rule": "cumulative"},
    "ipoc_counts_cycles": {"ipoc_increment": 1},
    "ipo_12ms": {"cycle_s": 0.012},
    "resends_ipoc": {"resend_ipoc": True},
}


@pytest.mark.parametrize("name", list(VARIANTS))
def test_the_driver_runs_every_controller_variant(name: str) -> None:
    """1.6 s of motion with reply 40 lost: RSI ends by the driver's Stop, no clamp and no
    acceleration step, and the axes follow the command exactly (three cycles late) after it."""
    variant = VARIANTS[name]
    cycle = variant.get("cycle_s", CYCLE)
    driver_config = {"guard": GuardConfig(cycle_s=cycle), "command_delay_s": cycle}
    driver, emulator = lockstep_pair(driver_config, faults={40: "drop_sen"}, **variant)
    n = int(round(1.6 / cycle))
    try:
        feed(driver, smooth_motion, n, cycle_s=cycle)
        state = driver.state()
    finally:
        driver.close()
        report = emulator.stop()
    stats = driver.stats()
    assert report.ended == "stop" and report.cycles == n + 2
    assert report.limit_violations == 0 and report.accel_violations == 0
    if variant.get("resend_ipoc"):
        # The lost reply is asked for again with the same IPOC and answered with the same reply.
        assert report.resent == 1 and report.late == 0 and stats.repeated_ipoc == 1
        assert stats.missed_replies == 0
    else:
        assert report.late == 1 and stats.missed_replies == 1 and stats.guard.resyncs == 1
    np.testing.assert_allclose(state.q_start, RSI_START_Q, atol=XML)
    assert np.all(np.isnan(state.q_setpoint)) == (not variant.get("send_aspos", True))
    k = np.arange(int(0.6 / cycle), report.cycles)
    expected = np.array([smooth_motion((i - 3) * cycle) for i in k])
    np.testing.assert_allclose(report.q_actual[k], expected, rtol=0, atol=XML)
    assert stats.rejected == {}


def test_the_emulator_cli_plays_the_variants(capsys) -> None:
    """``ttdrake rsi-emulator`` with every variant flag, lock-step, against a lock-step driver:
    one session of 0.2 s of controller time, answered throughout."""
    from rsi_fixtures import FOREVER, lockstep_driver

    from ttdrake.cli import main

    driver = lockstep_driver(guard=GuardConfig(cycle_s=0.012))
    driver.set_command(RSI_START_Q, FOREVER)
    argv = ["rsi-emulator", "--driver-port", str(driver.address[1]), "--duration", "0.24"]
    argv += ["--cycle-ms", "12", "--ipoc-increment", "1", "--delay-rule", "cumulative"]
    argv += ["--type-attribute", "TYPE", "--no-aspos", "--resend-ipoc", "--lockstep"]
    try:
        status = main([*argv, "--once", "--quiet"])
    finally:
        driver.close(0.2)
    out = capsys.readouterr().out
    assert status == 0 and "RSI ended: shutdown; cycles 20, late 0" in out
    stats = driver.stats()
    assert stats.rejected == {} and stats.sessions == 1
    assert driver.state().ipoc == 1019  # IPOC counted cycles: 1000 .. 1019
