"""The committed stubs are exactly what the generator makes from proto/ (no hand edits, no drift)."""

from pathlib import Path

import pytest

pytest.importorskip("grpc_tools")

from tests.conftest import assert_stubs_current, stub_generator

generate = stub_generator()


def test_regenerated_stubs_match_committed(tmp_path):
    assert_stubs_current(tmp_path / "gen")


def test_stubs_import_under_the_server_package_only():
    for path in generate.PACKAGE_DIR.rglob("*_pb2*.py"):
        text = path.read_text()
        assert "from interact" not in text and "import interact" not in text, path
        assert "torch" not in text, path


def test_every_proto_is_generated():
    names = {p.with_suffix("").as_posix() for p in generate.proto_files()}
    assert names == {"interact/v1/forecast", "inference/grpc_predict_v2"}
    for name in names:
        assert (generate.PACKAGE_DIR / f"{name}_pb2.py").is_file()
        assert (generate.PACKAGE_DIR / f"{name}_pb2_grpc.py").is_file()
        assert Path(generate.PROTO_ROOT / f"{name}.proto").is_file()
