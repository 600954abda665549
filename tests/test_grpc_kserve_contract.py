"""Our `inference` proto is wire-compatible with the stubs tritonclient ships.

Both define `inference.*` symbols, which cannot share one process's descriptor pool, so ours is
compiled to a descriptor set by protoc here instead of imported.
"""

import pytest

pytest.importorskip("grpc_tools")
service_pb2 = pytest.importorskip("tritonclient.grpc.service_pb2")

from google.protobuf import descriptor_pb2

from tests.conftest import stub_generator

generate = stub_generator()


def our_file(tmp_path) -> descriptor_pb2.FileDescriptorProto:
    from grpc_tools import protoc

    out = tmp_path / "set.pb"
    rc = protoc.main(
        ["protoc", f"-I{generate.PROTO_ROOT}", f"--descriptor_set_out={out}", "inference/grpc_predict_v2.proto"]
    )
    assert rc == 0
    files = descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes())
    return files.file[0]


def theirs(full_name: str) -> descriptor_pb2.DescriptorProto:
    proto = descriptor_pb2.DescriptorProto()
    service_pb2.DESCRIPTOR.pool.FindMessageTypeByName(full_name).CopyToProto(proto)
    return proto


def compare(ours: descriptor_pb2.DescriptorProto, full_name: str) -> None:
    reference = theirs(full_name)
    ref_fields = {f.number: f for f in reference.field}
    for f in ours.field:
        assert f.number in ref_fields, f"{full_name}.{f.name} (#{f.number}) unknown to tritonclient"
        r = ref_fields[f.number]
        assert (f.name, f.type, f.label, f.type_name) == (r.name, r.type, r.label, r.type_name), f"{full_name}.{f.name}"
    ref_nested = {n.name for n in reference.nested_type}
    for nested in ours.nested_type:
        assert nested.name in ref_nested, f"{full_name}.{nested.name}"
        compare(nested, f"{full_name}.{nested.name}")


def test_messages_match_tritonclient_field_for_field(tmp_path):
    ours = our_file(tmp_path)
    assert ours.package == "inference"
    for message in ours.message_type:
        compare(message, f"inference.{message.name}")


def test_service_methods_match_tritonclient(tmp_path):
    (service,) = our_file(tmp_path).service
    assert service.name == "GRPCInferenceService"
    reference = service_pb2.DESCRIPTOR.services_by_name["GRPCInferenceService"]
    for method in service.method:
        ref = reference.methods_by_name[method.name]
        assert method.input_type == "." + ref.input_type.full_name
        assert method.output_type == "." + ref.output_type.full_name
    assert {m.name for m in service.method} >= {
        "ServerLive", "ServerReady", "ModelReady", "ServerMetadata", "ModelMetadata", "ModelInfer"
    }
