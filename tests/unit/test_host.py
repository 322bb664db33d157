"""The machine record of every result (jaxpush.host) on hand-written /proc/cpuinfo files."""

from jaxpush import host

X86 = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 9R14
flags\t\t: fpu sse4_2 avx fma avx2 avx512f avx512bw avx512vl avx512_bf16 sha_ni
processor\t: 1
model name\t: AMD EPYC 9R14
flags\t\t: fpu sse4_2 avx fma avx2 avx512f avx512bw avx512vl avx512_bf16 sha_ni
"""
ARM = """processor\t: 0
BogoMIPS\t: 50.00
Features\t: fp asimd evtstrm aes sve sve2
"""


def test_vector_flags_and_model_from_cpuinfo(tmp_path, monkeypatch):
    f = tmp_path / "cpuinfo"
    f.write_text(X86)
    monkeypatch.setattr(host, "CPUINFO", str(f))
    assert host.cpu_model() == "AMD EPYC 9R14"
    assert host.vector_flags() == [
        "sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_bf16"
    ]  # fmt: skip
    f.write_text(ARM)
    assert host.vector_flags() == ["asimd", "sve", "sve2"]
    monkeypatch.setattr(host, "CPUINFO", str(tmp_path / "missing"))
    assert host.vector_flags() == [] and host.cpu_model()  # platform's answer
    # a parsed record given (describe reads the file once for both)
    info = {"model name": "X", "flags": "fma avx2 sse4_2"}
    assert host.cpu_model(info) == "X" and host.vector_flags(info) == ["sse4_2", "avx2", "fma"]


def test_describe_is_what_results_record():
    d = host.describe()
    assert set(host.MACHINE_FIELDS) <= set(d)
    assert d["backend"] and d["cores"] >= 1 and isinstance(d["vector_flags"], list)
    assert host.machine_differences(d, dict(d)) == []
    assert host.machine_differences(d, d | {"cores": d["cores"] + 1}) == ["cores"]
