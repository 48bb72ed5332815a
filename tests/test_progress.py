"""Progress bars in a log file: whole lines, no carriage returns; a terminal still gets tqdm's bar."""
import io

from pebc_torchrl.progress import progress_bar


class FakeTerminal(io.StringIO):
    def isatty(self):
        return True


def test_a_log_file_gets_whole_lines():
    stream = io.StringIO()
    with progress_bar(total=50, desc="train", file=stream, log_interval=0) as bar:
        for _ in range(50):
            bar.update(1)
    text = stream.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) >= 2 and all(line.startswith("train: ") for line in lines)
    assert "50/50" in lines[-1]


def test_the_log_interval_limits_the_lines():
    stream = io.StringIO()
    with progress_bar(total=1000, desc="train", file=stream, log_interval=3600) as bar:
        for _ in range(1000):
            bar.update(1)
    assert len(stream.getvalue().splitlines()) <= 3  # the start, (maybe) one refresh, the end


def test_a_terminal_gets_the_live_bar():
    stream = FakeTerminal()
    with progress_bar(total=5, desc="train", file=stream) as bar:
        bar.update(5)
    assert "\r" in stream.getvalue()
