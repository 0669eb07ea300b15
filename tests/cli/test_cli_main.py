import subprocess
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
    assert "usage" in capsys.readouterr().out


def test_unknown_command_is_an_argparse_error():
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2
