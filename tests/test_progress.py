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


def test_torchrl_lines_reach_a_log_file_plain_and_only_from_warning_up(monkeypatch):
    import io
    import logging

    from pebc_torchrl.progress import plain_torchrl_logs

    logger = logging.getLogger("torchrl")
    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    monkeypatch.setattr(logger, "handlers", [handler])
    monkeypatch.setattr(logger, "level", logging.INFO)
    monkeypatch.delenv("RL_LOGGING_LEVEL", raising=False)
    plain_torchrl_logs()
    logger.info("Initialized LazyTensorStorage")
    logger.warning("a warning")
    assert stream.getvalue() == "[torchrl][WARNING] a warning\n"  # no ANSI colour code, no INFO line
    monkeypatch.setenv("RL_LOGGING_LEVEL", "INFO")  # the user's own choice of level is kept
    logger.setLevel(logging.INFO)
    plain_torchrl_logs()
    logger.info("kept")
    assert stream.getvalue().endswith("[torchrl][INFO] kept\n")
