import subprocess
from pathlib import Path
import sys

import pytest

from cloudvision_vps.cli.main import COMMAND_MODULES, build_parser, main


def test_every_command_module_registers():
    parser = build_parser()
    help_text = parser.format_help()
    for cmd in ("world", "map", "models", "eval", "serve", "store", "localize", "demo"):
        assert cmd in help_text
    assert len(COMMAND_MODULES) == 7


def test_help_imports_no_heavy_library():
    code = ("import sys; from cloudvision_vps.cli.main import build_parser; build_parser(); "
            "heavy = [m for m in ('torch', 'open3d', 'faiss', 'onnxruntime', 'cv2') "
            "if m in sys.modules]; print(','.join(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "usage" in capsys.readouterr().err  # a usage error: help on stderr, exit 2


def test_unknown_command_is_an_argparse_error():
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2


def _all_parsers(parser):
    import argparse

    todo, out = [parser], []
    while todo:
        p = todo.pop()
        out.append(p)
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                todo.extend(a.choices.values())
    return out


def test_help_of_every_command_is_clean():
    parsers = _all_parsers(build_parser())
    assert len(parsers) > 20
    for p in parsers:
        text = p.format_help()
        assert "(default: None)" not in text, p.prog
        assert "default: False" not in text, p.prog
        for line in text.splitlines():  # no default said twice
            assert line.count("default") <= 1 or "(default" not in line, (p.prog, line)
        if p.prog.split()[-1] in ("build", "localize"):
            for flag in ("--format", "--poses", "--image-topic", "--bag-poses", "--poses-format"):
                if flag in text:
                    help_of = [a.help for a in p._actions if flag in a.option_strings]
                    assert all(help_of), (p.prog, flag)
        assert "exit codes: 0 ok; 1 runtime failure" in text, p.prog


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.startswith("cloudvision ")


@pytest.mark.parametrize("argv", [["-v", "models", "list"], ["models", "list", "-v"]])
def test_verbose_before_or_after_the_command(argv, monkeypatch):
    import logging

    import cloudvision_vps.cli.main as m

    seen = {}
    monkeypatch.setattr(m, "setup_logging", lambda v: seen.setdefault("v", v))
    monkeypatch.setattr("cloudvision_vps.models.cli.cmd_list", lambda args: 0, raising=True)
    parser = build_parser()
    args = parser.parse_args(argv)
    assert args.verbose == 1 and not args.quiet
    assert logging.getLogger("cloudvision_vps") is not None


def test_logging_levels():
    import logging

    from cloudvision_vps.cli.main import setup_logging

    def enabled(name, level):
        return logging.getLogger(name).isEnabledFor(level)

    try:
        setup_logging(-1)  # -q
        assert not enabled("cloudvision_vps.x", logging.INFO) and enabled("x", logging.WARNING)
        setup_logging(0)
        assert enabled("cloudvision_vps.x", logging.INFO) and not enabled("httpx", logging.INFO)
        setup_logging(1)  # -v: our debug, one line per request, not httpcore
        assert enabled("cloudvision_vps.x", logging.DEBUG) and enabled("httpx", logging.INFO)
        assert not enabled("other", logging.DEBUG)
        setup_logging(2)  # -vv: other libraries' debug, still not httpcore's
        assert enabled("other", logging.DEBUG) and not enabled("httpcore.http11", logging.DEBUG)
        setup_logging(3)
        assert enabled("httpcore.http11", logging.DEBUG)
    finally:
        setup_logging(0)


def test_missing_extra_is_one_line_and_exit_1(capsys, monkeypatch):
    import cloudvision_vps.server.cli as server_cli

    def serve(args):
        raise ModuleNotFoundError("No module named 'uvicorn'", name="uvicorn")

    monkeypatch.setattr(server_cli, "cmd_serve", serve)
    # the parser binds the function at registration: patch before building it
    assert main(["serve"]) == 1
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [
        "error: `cloudvision serve` needs the 'server' extra (module 'uvicorn' is not "
        "installed): pip install 'cloudvision-vps[server]'"]


def test_our_own_missing_module_keeps_the_traceback(monkeypatch):
    import cloudvision_vps.server.cli as server_cli

    def serve(args):
        raise ModuleNotFoundError("No module named 'cloudvision_vps.nope'", name="cloudvision_vps.nope")

    monkeypatch.setattr(server_cli, "cmd_serve", serve)
    with pytest.raises(ModuleNotFoundError):
        main(["serve"])


def test_usage_and_runtime_errors(capsys, monkeypatch):
    from cloudvision_vps.errors import CommandError, UsageError

    import cloudvision_vps.server.cli as server_cli

    for exc, code in ((UsageError("bad flag"), 2), (CommandError("server said no"), 1)):
        def serve(args, exc=exc):
            raise exc
        monkeypatch.setattr(server_cli, "cmd_serve", serve)
        assert main(["serve"]) == code
        assert capsys.readouterr().err == f"error: {exc}\n"


def test_progress_only_on_a_tty(monkeypatch):
    import cloudvision_vps.server.cli as server_cli

    seen = []
    monkeypatch.setattr(server_cli, "cmd_serve", lambda args: seen.append(args.progress) or 0)

    class Tty:
        def isatty(self):
            return True

        def write(self, s):
            return len(s)

        def flush(self):
            pass

    assert main(["serve"]) == 0 and seen[-1] is False  # pytest's stderr is not a terminal
    monkeypatch.setattr(sys, "stderr", Tty())
    assert main(["serve"]) == 0 and seen[-1] is True
    assert main(["serve", "-q"]) == 0 and seen[-1] is False
    assert main(["serve", "--no-progress"]) == 0 and seen[-1] is False


def test_json_into_a_closed_pipe_ends_quietly(tmp_path):
    """`cloudvision models list --json | head -c 1`: no BrokenPipeError traceback."""
    exe = Path(sys.executable).with_name("cloudvision")
    out = subprocess.run(f"'{exe}' models list --json | head -c 1", shell=True,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout == "["
    assert "Traceback" not in out.stderr and "BrokenPipe" not in out.stderr, out.stderr


def test_a_library_install_hint_is_one_line(capsys, monkeypatch):
    import cloudvision_vps.server.cli as server_cli

    def serve(args):
        raise ImportError("faiss is needed: pip install 'cloudvision-vps[server]'")

    monkeypatch.setattr(server_cli, "cmd_serve", serve)
    assert main(["serve"]) == 1
    assert capsys.readouterr().err == "error: faiss is needed: pip install 'cloudvision-vps[server]'\n"


def test_serve_turns_uvicorns_access_log_off(monkeypatch, tmp_path):
    """The app logs one access line per request itself: uvicorn's would be a second."""
    uvicorn = pytest.importorskip("uvicorn")
    calls = []
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: calls.append(kw))
    monkeypatch.setenv("CLOUDVISION_API_KEYS", '{"k-0123456789abcdef": "admin"}')
    for key in ("STORE_DIR", "HOST", "PORT", "WORKERS"):  # serve --workers sets them: restore
        monkeypatch.setenv(f"CLOUDVISION_{key}", "")
        monkeypatch.delenv(f"CLOUDVISION_{key}")
    assert main(["serve", "--store", str(tmp_path / "store")]) == 0
    assert main(["serve", "--store", str(tmp_path / "store"), "--workers", "2"]) == 0
    assert len(calls) == 2 and all(kw["access_log"] is False for kw in calls)
