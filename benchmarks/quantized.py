"""Does an int8 graph pay? Dynamic quantisation of the MatMul weights, timed against the fp32 graph.

    python benchmarks/quantized.py

``onnxruntime.quantization.quantize_dynamic`` stores MatMul weights as int8 and quantises the
activations on the fly (``DynamicQuantizeLinear`` + ``MatMulInteger``). That pays when the MatMuls
are large; in this model (d_model 64) they are tiny and the extra quantise/cast nodes cost more than
the int8 arithmetic saves. The graph is written to a temporary folder and only ever measured; it is
shipped as a model (``model_store/interact-int8``) only if it is faster.
"""

from __future__ import annotations

import json
import logging
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import raw_ort  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def quantize(model: Path, out: Path) -> Path:
    from onnxruntime.quantization import QuantType, quantize_dynamic

    logging.getLogger().setLevel(logging.ERROR)  # its advice to pre-process the graph is noise here
    quantize_dynamic(str(model), str(out), weight_type=QuantType.QInt8, op_types_to_quantize=["MatMul"])
    return out


def compare(model: Path, ks: list[int], repeats: int = 200) -> list[dict]:
    """fp32 and int8 p50 (ms) per K, the two timed alternately so that machine load hits both alike."""
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        int8 = quantize(model, Path(folder) / "model.int8.onnx")
        for k in ks:
            reps = max(20, repeats // max(1, k // 16))
            fp32_a = raw_ort.latency(model, k, reps)
            int8_a = raw_ort.latency(int8, k, reps)
            fp32_b = raw_ort.latency(model, k, reps)
            int8_b = raw_ort.latency(int8, k, reps)
            fp32 = min(fp32_a["p50_ms"], fp32_b["p50_ms"])
            q = min(int8_a["p50_ms"], int8_b["p50_ms"])
            rows.append({"k": k, "fp32_p50_ms": fp32, "int8_p50_ms": q, "int8_over_fp32": q / fp32})
    return rows


def main() -> int:
    model = REPO / "model_store" / "interact" / "1" / "model.onnx"
    for row in compare(model, [1, 8, 64, 256]):
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
