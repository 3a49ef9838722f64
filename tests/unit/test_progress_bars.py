"""Progress bars: on for a terminal, off for logs and under --quiet."""
import io

import pytest

from gsmap import progress


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture(autouse=True)
def _keep_progress_state():
    before = progress._STATE["enabled"]
    yield
    progress.set_enabled(before)


def test_bar_draws_on_a_terminal():
    out = _Tty()
    progress.set_enabled(True)
    assert list(progress.bar(range(3), desc="work", file=out)) == [0, 1, 2]
    assert "work" in out.getvalue()


def test_bar_is_silent_when_stderr_is_a_log():
    log = io.StringIO()             # not a TTY: a redirected stderr or CI
    progress.set_enabled(True)
    assert list(progress.bar(range(3), desc="work", file=log)) == [0, 1, 2]
    assert log.getvalue() == ""


def test_bar_is_silent_when_disabled():
    out = _Tty()
    progress.set_enabled(False)
    assert list(progress.bar(range(3), desc="work", file=out)) == [0, 1, 2]
    assert out.getvalue() == ""
