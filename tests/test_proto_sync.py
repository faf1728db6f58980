"""The generated protobuf module matches schemas/proto/ballcal.proto (run `make proto` if not)."""

from __future__ import annotations

from pathlib import Path

from google.protobuf import descriptor_pb2

from ballcal.schemas.gen import ballcal_pb2
from tests.conftest import REPO


def test_generated_python_matches_proto(tmp_path: Path) -> None:
    from grpc_tools import protoc

    out = tmp_path / "set.pb"
    proto_dir = REPO / "schemas" / "proto"
    code = protoc.main(
        [
            "protoc",
            f"-I{proto_dir}",
            f"--descriptor_set_out={out}",
            str(proto_dir / "ballcal.proto"),
        ]
    )
    assert code == 0
    compiled = descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes()).file[0]
    for message in compiled.message_type:  # protoc adds derived json names; the module omits them
        for field in message.field:
            field.ClearField("json_name")
    committed = descriptor_pb2.FileDescriptorProto()
    ballcal_pb2.DESCRIPTOR.CopyToProto(committed)
    assert compiled == committed, "schemas/gen is stale: run `make proto` and commit the result"
