"""Per-kernel profile of the compiled closed loop with Linux ``perf``.

    NUMBA_CACHE_DIR=$(mktemp -d) python benchmarks/profile_core.py \\
        [--envs 1] [--seconds 8] [--guidance-every 1]

The paper closed loop of ``bench_core.py`` is compiled in this process (hence the
fresh ``NUMBA_CACHE_DIR``: a kernel loaded from Numba's cache keeps no LLVM module to
name its functions), warmed up, then timed while ``perf record -p`` samples this
process; the compiled functions of every loaded overload (the driver's library links
every kernel it calls) are written to ``/tmp/perf-<pid>.map`` so that ``perf report``
names them. Prints the share of each symbol of the samples in compiled code and libm.
Needs ``perf`` on the PATH and permission to attach to a process of the same user.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def _symbols() -> dict[int, str]:
    """Address -> name of every compiled function of the package's overloads."""
    from numba.core.registry import CPUDispatcher

    syms: dict[int, str] = {}
    seen: set[int] = set()
    for mname, mod in list(sys.modules.items()):
        if not mname.startswith("uav_subsume_env"):
            continue
        for v in list(vars(mod).values()):
            if not isinstance(v, CPUDispatcher) or id(v) in seen:
                continue
            seen.add(id(v))
            for cres in v.overloads.values():
                lib = cres.library
                module = getattr(lib, "_final_module", None)
                for fn in [] if module is None else module.functions:
                    if not fn.is_declaration:
                        addr = lib.get_pointer_to_function(fn.name)
                        if addr:
                            syms.setdefault(addr, _short(fn.name))
    return syms


def _short(name: str) -> str:
    """``module.function`` from a Numba-mangled name (``_ZN15uav_subsume_env8guidance
    11subsumption9compose_kB2v6...``: length-prefixed words)."""
    if not name.startswith("_ZN"):
        return name
    rest, words = name[3:], []
    while rest[:1].isdigit():
        k = re.match(r"\d+", rest).group(0)
        words.append(rest[len(k) : len(k) + int(k)])
        rest = rest[len(k) + int(k) :]
    words = [w for w in words if w not in ("uav_subsume_env", "cpython")]
    return ".".join(words[-2:]) if words else name


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument(
        "--guidance-every", type=int, default=1, help="substeps per guidance step"
    )
    a = ap.parse_args()
    if shutil.which("perf") is None:
        sys.exit("perf is not on the PATH")
    from bench_core import bench

    G = a.guidance_every
    bench(a.envs, 1.0, guidance_every=G)  # compile and warm up
    data = os.path.join(tempfile.mkdtemp(), "perf.data")
    rec = subprocess.Popen(
        ["perf", "record", "-F", "1999", "-p", str(os.getpid()), "-o", data],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        rate = bench(a.envs, a.seconds, guidance_every=G)
    finally:
        rec.send_signal(signal.SIGINT)
        rec.wait()
    syms = _symbols()
    addrs = sorted(syms)
    with open(f"/tmp/perf-{os.getpid()}.map", "w") as f:
        for k, addr in enumerate(addrs):
            size = (addrs[k + 1] - addr) if k + 1 < len(addrs) else 1 << 16
            f.write(f"{addr:x} {min(size, 1 << 20):x} {syms[addr]}\n")
    rep = subprocess.run(
        ["perf", "report", "-i", data, "--no-children", "--sort", "dso,symbol"],
        capture_output=True,
        text=True,
    ).stdout
    rows = []
    for line in rep.splitlines():
        m = re.match(r"\s*([\d.]+)%\s+(\S.*?)\s+\[\.\]\s+(.*)$", line)
        if m and ("JIT" in m.group(2) or "perf-" in m.group(2) or "libm" in m.group(2)):
            name = re.sub(r"(\s+-)+\s*$", "", m.group(3)).strip()
            rows.append((float(m.group(1)), name))
    total = sum(p for p, _ in rows) or 1.0
    print(f"{a.envs} env(s) x 7 UAVs: {rate:,.0f} aircraft-s/s while sampled")
    print(f"share of the samples in compiled code and libm ({total:.1f} % of all):")
    for p, name in rows[: a.top]:
        print(f"  {100 * p / total:5.1f} %  {name}")


if __name__ == "__main__":
    main()
