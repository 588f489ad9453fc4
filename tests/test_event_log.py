"""The engine's event log under a flood (bench.engine.service_views.EventLog): a burst of the
same alarm (600 e-stops from many clients, a held key) is counted on one entry, so the alarms
kept before it, unacknowledged faults among them, stay."""
from __future__ import annotations

from seabench.bench.engine.service_views import EventLog


def test_a_burst_of_one_alarm_is_counted_on_one_entry_and_pushes_nothing_out():
    log = EventLog(maxlen=10, alarms_maxlen=3)
    fault = log.add("fault", "leg3 drive alarm AL009", severity="alarm", needs_ack=True)
    first = log.add("fault", "fault → fault: emergency stop requested", who="client 0",
                    severity="alarm", needs_ack=True)
    for n in range(1, 600):
        again = log.add("fault", "fault → fault: emergency stop requested", who=f"client {n}",
                        severity="alarm", needs_ack=True)
        assert again["id"] == first["id"]
    alarms = log.list(severity="alarm")
    assert [e["id"] for e in alarms] == [fault["id"], first["id"]]     # the fault stayed
    burst = alarms[1]
    assert burst["repeats"] == 599 and burst["last_who"] == "client 599"
    assert burst["who"] == "client 0" and burst["last_utc"] >= burst["utc"]
    assert log.unacknowledged() == 2
    # the next event takes the next id: the repeats used none
    nxt = log.add("command", "reset")
    assert nxt["id"] == first["id"] + 1


def test_an_acknowledged_alarm_or_another_text_is_a_new_entry_interleaved_ones_repeat():
    log = EventLog(maxlen=10, alarms_maxlen=5)
    a = log.add("estop", "emergency stop by ana from 10.0.0.2", severity="alarm")
    log.acknowledge(a["id"], "ana")
    b = log.add("estop", "emergency stop by ana from 10.0.0.2", severity="alarm")
    c = log.add("estop", "emergency stop by bob from 10.0.0.3", severity="alarm")
    d = log.add("estop", "emergency stop by ana from 10.0.0.2", severity="alarm")
    # a after its acknowledgement is b, a new entry; c is another text; d repeats b
    assert len({a["id"], b["id"], c["id"]}) == 3 and d["id"] == b["id"]
    assert [e.get("repeats", 0) for e in log.list(severity="alarm")] == [0, 1, 0]
