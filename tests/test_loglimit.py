"""The controller's log limiter: a peer's repeated bad input is a few lines, not one each."""

from blacklion.protocol.loglimit import LogLimiter


def test_the_first_lines_of_a_kind_then_a_count_every_interval_and_at_the_end():
    lim = LogLimiter(first=2, every_s=10.0)
    out = []
    for i in range(1000):
        out += lim.lines("refused", f"refused {i}", now=i * 0.02)  # 20 s of refusals
    out += lim.lines("other", "other 0", now=20.0)  # another kind has its own first lines
    out += lim.flush()
    assert out[:2] == ["refused 0", "refused 1"]
    counts = [int(line.split(": ")[1].split()[0]) for line in out if "more like" in line]
    assert sum(counts) == 998 and len(counts) == 2  # one at 10 s, the rest at the end
    assert "other 0" in out and lim.suppressed == 998
    assert lim.flush() == []  # nothing owed twice
