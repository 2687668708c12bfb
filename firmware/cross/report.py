#!/usr/bin/env python3
"""Size and worst-case stack report of the Cortex-M7 build (make cross-report).

    python3 cross/report.py [BUILD_DIR] [--json]      (BUILD_DIR: build/cross)

Sizes
  - per firmware/lib module: the object's code (.text), unwind index
    (.ARM.exidx), constants (.rodata), initialised data (.data) and .bss;
  - per sketch, the part that is ours after --gc-sections: what the linker
    kept from the sketch's main.cpp and from libtfw.a, read from the link map
    of build/cross/sketch_*.elf (the stubs, libc and libstdc++ are not ours);
  - placed as the Teensy core's linker script (teensy4/imxrt1062*.ld) places
    them: code and exidx run from ITCM, constants, data and bss live in DTCM
    (ITCM + DTCM share the 512 KB of RAM1 in 32 KB banks), code, constants
    and initial data are also stored in flash (Teensy 4.0: 1984 KB, 4.1:
    7936 KB); OCRAM (RAM2, 512 KB) holds only DMAMEM buffers and the heap,
    which firmware/lib does not use.

Stack
  From -fstack-usage / -fcallgraph-info=su (the .ci files next to the
  objects): each function's static frame, and the deepest path through our
  functions from each entry point. An indirect call is resolved by its call
  site: `->line(` / `.line(` reaches every LineSink implementation, `write(`
  every ByteSink implementation in our code. Calls that leave our code (libc,
  libm, libgcc, the board libraries) are listed, not counted.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

FW = Path(__file__).resolve().parents[1]
ARM_SIZE = "arm-none-eabi-size"
KB = 1024
TEENSY = {  # bytes
    "flash_t40": 1984 * KB, "flash_t41": 7936 * KB, "ram1": 512 * KB, "ocram": 512 * KB,
}
ROOTS = {
    "gimbal": [("loop() (2 kHz FOC loop)", "_Z4loopv"),
               ("GimbalCore::tick", "_ZN3tfw6gimbal10GimbalCore4tickEmPKNS0_15AxisMeasurementE"),
               ("GimbalCore::on_rx", "_ZN3tfw6gimbal10GimbalCore5on_rxEPKhj"),
               ("setup()", "_Z5setupv")],
    "airborne": [("loop() (IMU / telemetry loop)", "_Z4loopv"),
                 ("BeaconCore::on_imu", "_ZN3tfw6beacon10BeaconCore6on_imuEmRKNS0_4QuatEPKffPhj"),
                 ("BeaconCore::on_gps", "_ZN3tfw6beacon10BeaconCore6on_gpsERKNS0_6NavPvtE"),
                 ("BeaconCore::on_baro", "_ZN3tfw6beacon10BeaconCore7on_baroEd"),
                 ("setup()", "_Z5setupv")],
}


def kind_of(section: str) -> str | None:
    if section.startswith(".text"):
        return "code"
    if section.startswith(".ARM.exidx") or section.startswith(".ARM.extab"):
        return "exidx"
    if section.startswith(".rodata"):
        return "rodata"
    if section.startswith(".data"):
        return "data"
    if section.startswith(".bss") or section == "COMMON":
        return "bss"
    return None


def object_sizes(obj: Path) -> dict[str, int]:
    out = subprocess.run([ARM_SIZE, "-A", "-d", str(obj)], capture_output=True, text=True,
                         check=True).stdout
    sizes = dict.fromkeys(("code", "exidx", "rodata", "data", "bss"), 0)
    for line in out.splitlines()[2:]:
        parts = line.split()
        if len(parts) >= 2 and parts[1].isdigit():
            k = kind_of(parts[0])
            if k:
                sizes[k] += int(parts[1])
    return sizes


def map_sizes(map_file: Path, ours: re.Pattern) -> dict[str, dict[str, int]]:
    """Input sections kept in the link, summed per input file matching `ours`."""
    text = map_file.read_text()
    text = text[text.index("Linker script and memory map"):]
    per: dict[str, dict[str, int]] = defaultdict(lambda: dict.fromkeys(
        ("code", "exidx", "rodata", "data", "bss"), 0))
    pending = None
    for line in text.splitlines():
        m = re.match(r"^ (\S+)\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S.*)$", line)
        if m is None and pending is not None:
            m2 = re.match(r"^\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S.*)$", line)
            if m2:
                m = (pending, m2.group(1), m2.group(2), m2.group(3))
            pending = None
        elif m is not None:
            m = m.groups()
            pending = None
        if m is None:
            m3 = re.match(r"^ (\.\S+|COMMON)\s*$", line)
            pending = m3.group(1) if m3 else None
            continue
        section, _addr, size, src = m
        k = kind_of(section)
        if k and ours.search(src):
            name = src.split("(")[-1].rstrip(")") if "(" in src else Path(src).name
            per[name][k] += int(size, 16)
    return dict(per)


def placed(s: dict[str, int]) -> dict[str, int]:
    return {"flash": s["code"] + s["exidx"] + s["rodata"] + s["data"],
            "itcm": s["code"] + s["exidx"], "dtcm": s["rodata"] + s["data"] + s["bss"]}


# ---------------------------------------------------------------- stack

NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"(?: label: "([^"]*)")?')


def load_graph(ci_files: list[Path]):
    frames: dict[str, tuple[int, str, str]] = {}  # title -> (bytes, qualifier, pretty name)
    pretty: dict[str, str] = {}
    edges: dict[str, list[tuple[str, str]]] = defaultdict(list)
    for ci in ci_files:
        for line in ci.read_text().splitlines():
            m = NODE.match(line)
            if m:
                title, label = m.groups()
                parts = label.split("\\n")
                if re.match(r"(constprop|isra|part)\b", parts[0]) and len(parts) > 1:
                    parts[0] = f"{parts[1].rsplit(':', 1)[0]}[{parts[0].split('(')[0]}]()"  # a clone
                pretty.setdefault(title, parts[0])
                fm = re.search(r"(\d+) bytes \(([^)]*)\)", label)
                if fm:
                    frames[title] = (int(fm.group(1)), fm.group(2), parts[0])
                continue
            m = EDGE.match(line)
            if m:
                edges[m.group(1)].append((m.group(2), m.group(3) or ""))
    return frames, pretty, edges


def indirect_targets(site: str, frames) -> list[str]:
    """Which of our virtual functions an indirect call site can reach."""
    try:
        path, line_no = site.split(":")[:2]
        src = (FW / path).read_text().splitlines()[int(line_no) - 1]
    except (ValueError, OSError, IndexError):
        src = ""
    if "line(" in src:
        want = "::line(const char*, size_t)"
    elif "write(" in src:
        want = "::write(const uint8_t*, size_t)"
    else:
        return ["?indirect@" + site]
    return [t for t, (_, _, name) in frames.items() if name.startswith("virtual") and want in name]


def worst_stack(root: str, frames, pretty, edges):
    """(bytes, path, externals, dynamic) of the deepest path from root."""
    memo: dict[str, tuple[int, list[str]]] = {}
    externals: set[str] = set()
    dynamic: set[str] = set()

    def visit(fn: str, stack: tuple[str, ...]) -> tuple[int, list[str]]:
        if fn in memo:
            return memo[fn]
        if fn in stack:
            raise RuntimeError(f"recursion through {pretty.get(fn, fn)}: no static bound")
        if fn not in frames:
            externals.add(pretty.get(fn, fn))
            return 0, []
        own, qual, name = frames[fn]
        if qual != "static":
            dynamic.add(f"{name} ({qual})")
        best, best_path = 0, []
        for target, site in edges.get(fn, []):
            targets = indirect_targets(site, frames) if target == "__indirect_call" else [target]
            for t in targets:
                if t.startswith("?"):
                    externals.add(t)
                    continue
                d, p = visit(t, stack + (fn,))
                if d > best:
                    best, best_path = d, p
        memo[fn] = (own + best, [f"{name} {own}"] + best_path)
        return memo[fn]

    total, path = visit(root, ())
    return total, path, sorted(externals), sorted(dynamic)


def short(name: str) -> str:
    name = re.sub(r" \[clone [^\]]*\]", "", name)
    name = re.sub(r"^(virtual )?[\w:<>, *&]+? (?=[\w:~]+\()", "", name)  # drop the return type
    return re.sub(r"\(.*\)", "()", name.replace("tfw::", ""))


def main(argv: list[str]) -> int:
    build = Path(argv[1]) if len(argv) > 1 and not argv[1].startswith("-") else FW / "build" / "cross"
    as_json = "--json" in argv
    lib_objs = sorted((build / "lib").glob("*.o"))
    if not lib_objs:
        print(f"report: no objects in {build}/lib: run make -C firmware cross first", file=sys.stderr)
        return 1
    report: dict = {"lib": {}, "sketch": {}, "stack": {}}
    for o in lib_objs:
        report["lib"][o.stem] = object_sizes(o)
    ours = re.compile(r"(libtfw\.a\(|/sketch/)")
    for sk in ROOTS:
        per = map_sizes(build / f"sketch_{sk}.map", ours)
        report["sketch"][sk] = per
        frames, pretty, edges = load_graph(sorted((build / "lib").glob("*.ci"))
                                           + [build / "sketch" / f"{sk}.ci"])
        for label, root in ROOTS[sk]:
            total, path, ext, dyn = worst_stack(root, frames, pretty, edges)
            report["stack"][f"{sk}: {label}"] = {"bytes": total, "path": path, "externals": ext,
                                                  "dynamic": dyn}
    if as_json:
        print(json.dumps(report, indent=1))
        return 0

    cols = ("code", "rodata", "data", "bss")  # (.ARM.exidx: none, -fno-exceptions; in flash/ITCM)
    print("firmware/lib, per module (Cortex-M7 objects, -O2, bytes):\n")
    print("| module | code | rodata | data | bss |")
    print("|---|---:|---:|---:|---:|")
    tot = dict.fromkeys(cols, 0)
    for name, s in report["lib"].items():
        print(f"| {name} | " + " | ".join(str(s[c]) for c in cols) + " |")
        for c in cols:
            tot[c] += s[c]
    print("| **all of lib/** | " + " | ".join(f"**{tot[c]}**" for c in cols) + " |")
    print("\nEach sketch's part that is ours, as linked (--gc-sections), placed as on the Teensy:\n")
    print("| sketch | from | code | rodata | data | bss | flash | ITCM | DTCM |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    all_cols = ("code", "exidx", "rodata", "data", "bss")
    for sk, per in report["sketch"].items():
        tot = dict.fromkeys(all_cols, 0)
        lib = dict.fromkeys(all_cols, 0)
        for obj, s in per.items():
            for c in all_cols:
                tot[c] += s[c]
                if obj != f"{sk}.o":
                    lib[c] += s[c]
        main_o = per.get(f"{sk}.o", dict.fromkeys(all_cols, 0))
        for label, s in (("main.cpp", main_o), ("lib/", lib), ("**ours**", tot)):
            p = placed(s)
            print(f"| {sk} | {label} | " + " | ".join(str(s[c]) for c in cols)
                  + f" | {p['flash']} | {p['itcm']} | {p['dtcm']} |")
        p = placed(tot)
        board = "t40" if sk == "airborne" else "t41"
        print(f"| {sk} | share of Teensy {'4.0' if board == 't40' else '4.1'} | | | | | "
              f"{100 * p['flash'] / TEENSY['flash_' + board]:.2f} % | "
              f"{100 * p['itcm'] / TEENSY['ram1']:.2f} % of RAM1 | "
              f"{100 * p['dtcm'] / TEENSY['ram1']:.2f} % of RAM1 |")
    print("\nWorst-case stack (static frames along the deepest path through our code):\n")
    print("| entry point | bytes | deepest path | not counted (outside our code) |")
    print("|---|---:|---|---|")
    for label, s in report["stack"].items():
        path = " → ".join(short(p.rsplit(" ", 1)[0]) + " " + p.rsplit(" ", 1)[1] for p in s["path"])
        ext = ", ".join(sorted({short(e) for e in s["externals"]}))
        dyn = f" (dynamic: {', '.join(s['dynamic'])})" if s["dynamic"] else ""
        print(f"| {label} | {s['bytes']}{dyn} | {path} | {ext} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
