"""The progress line: written only to a terminal, silent otherwise or when quiet."""
import io

from lpvff.cli.progress import Progress


class Tty(io.StringIO):
    def isatty(self):
        return True


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_progress_on_a_terminal_shows_stage_and_fraction_and_clears():
    out, clock = Tty(), Clock()
    p = Progress(stream=out, interval=1.0, clock=clock)
    assert p.enabled
    with p.stage("reducing", total=4) as step:
        clock.t = 0.5
        step()                      # within the interval: not redrawn
        assert "(1/4)" not in out.getvalue()
        clock.t = 1.6
        step()
        assert "reducing:  50 % (2/4), 1.6 s" in out.getvalue()
        clock.t = 1.7
        step(2)                     # the last step is always drawn
        assert "100 % (4/4)" in out.getvalue()
    # cleared at the end: the final characters blank the line and return the cursor
    assert out.getvalue().endswith("\r")
    assert out.getvalue().rsplit("\r", 2)[-2].strip() == ""


def test_progress_is_silent_when_not_a_terminal_or_quiet():
    for p in (Progress(stream=io.StringIO()), Progress(quiet=True, stream=Tty())):
        assert not p.enabled
        with p.stage("x", total=3) as step:
            for _ in range(3):
                step()
        p.done()
        assert p.stream.getvalue() == ""


def test_line_without_total_counts():
    assert Progress.line("reading", 7, None, 2.04) == "reading: 7, 2.0 s"
    assert Progress.line("fit", 3, 2, 0.0).startswith("fit: 100 %")
