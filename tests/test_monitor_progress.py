"""Progress lines: labelled, and the final line printed once."""
import io

from diagrams.run.monitor import Progress


def test_final_progress_line_is_printed_once_with_its_label():
    stream = io.StringIO()
    progress = Progress(10.0, "calibration (PD)", interval=0.0, stream=stream)
    progress(5.0)
    progress(10.0)               # the last chunk of advance()
    progress(10.0, force=True)   # advance()'s closing call: not a second 100 % line
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2
    assert all(line.startswith("[calibration (PD)]") for line in lines)
    assert "100.0 %" in lines[-1]


def test_quiet_progress_prints_nothing():
    stream = io.StringIO()
    Progress(10.0, "x", quiet=True, stream=stream)(10.0, force=True)
    assert stream.getvalue() == ""


def test_final_line_once_when_the_chunks_sum_short_of_the_duration():
    # 50 chunks of 251.4 / 50 add up to 251.39999999999986: the same printed line, not a second one
    stream = io.StringIO()
    progress = Progress(251.4, "full scenario", interval=0.0, stream=stream)
    t = 0.0
    for _ in range(50):
        t += 251.4 / 50
    assert t != 251.4
    progress(t)
    progress(251.4, force=True)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 1 and "100.0 %" in lines[0]
