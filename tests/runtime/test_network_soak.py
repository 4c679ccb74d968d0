"""The soak run (``morphostyle bench --soak``) in small: a few chunk-mode streams over two connections at
their native rate lose and reorder no frame, and the report carries its RSS samples."""

from __future__ import annotations

from morphostyle.runtime.bench import run_soak


def test_a_short_soak_loses_and_reorders_nothing():
    r = run_soak(streams=4, seconds=4.0, warm_s=1.0, clients=2)
    assert r["ok"], r
    assert r["frames_sent"] == r["frames_received"] == 4 * 80
    assert r["frames_lost"] == r["frames_reordered"] == 0 and r["closed"] == 4
    assert r["rss_warm_mib"] > 0 and r["rss_end_mib"] > 0
