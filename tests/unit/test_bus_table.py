"""Swarm bus neighbour table (swarm_ctl.bus.table): staleness, range γ, own system id."""

from swarm_ctl.bus.table import PeerTable


def test_table_staleness_range_and_own_id():
    t = PeerTable(own_system_id=1, stale_after_s=2.0)
    t.update_position(1, 0.0, [0, 0, 0], [0, 0, 0])  # own id ignored
    t.update_position(2, 0.0, [100, 0, -50], [0, 0, 0])
    t.update_position(3, 1.5, [2000, 0, -50], [0, 0, 0])
    assert len(t) == 2
    assert [p.system_id for p in t.neighbours([0, 0, -50], range_m=1000.0)] == [2]
    assert [p.system_id for p in t.neighbours([0, 0, -50], 1000.0, now_s=2.5)] == []  # 2 is stale
    assert t.prune(2.5) == [2]
    assert t.prune(2.6) == []  # dropped once
    assert [p.system_id for p in t.all()] == [3]
