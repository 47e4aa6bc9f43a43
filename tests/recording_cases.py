"""Recording files shared by the tests of the two readers (Python's ``load_session`` and the station's replay).

Each case is ``(name, file name, bytes, columns, units)``: :data:`REFUSED` are files both readers must refuse
with the same message, :data:`ACCEPTED` files both must read to the same samples.
"""

from __future__ import annotations

import numpy as np

H3 = "t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z"
HD = H3 + ",desired_x,desired_y,desired_z"


def _rows(n: int, dt: float, cols: int, *, t0: float = 0.0, scale: float = 1.0, seed: int = 0) -> str:
    """n rows of a smooth hand-like motion (cols − 1 positions) at period dt, in the file's numbers."""
    rng = np.random.default_rng(seed)
    t = t0 + dt * np.arange(n)
    phase = rng.uniform(0, 2 * np.pi, cols - 1)
    pos = 0.04 * np.sin(0.9 * t[:, None] + phase) * scale
    return "".join(",".join([f"{ti:.10g}"] + [f"{v:.10g}" for v in p]) + "\n" for ti, p in zip(t, pos))


def _mm(n=20, dt=0.001, header=H3, **kw) -> str:
    return f"# units: mm\n{header}\n" + _rows(n, dt, header.count(",") + 1, scale=1000.0, **kw)


REFUSED = [
    ("empty", "a.csv", b"", None, None),
    ("comments only", "a.csv", b"# units: mm\n# nothing else\n", None, None),
    ("units twice", "a.csv", ("# units: mm\n# units: cm\n" + H3 + "\n" + _rows(5, 0.001, 7)).encode(), None, None),
    ("a column twice", "a.csv", _mm(header=H3 + ",expert_x").encode(), None, None),
    ("a header only", "a.csv", f"# units: mm\n{H3}\n".encode(), None, None),
    ("extra values", "a.csv", (_mm(5) + "0.006,1,2,3,4,5,6,7\n").encode(), None, None),
    ("too few values", "a.csv", (_mm(5) + "0.006,1,2,3\n").encode(), None, None),
    ("not a number", "a.csv", (_mm(5) + "0.006,1,2,abc,4,5,6\n").encode(), None, None),
    ("hexadecimal", "a.csv", (_mm(5) + "0.006,1,2,0x10,4,5,6\n").encode(), None, None),
    ("underscore", "a.csv", (_mm(5) + "0.006,1,2,1_0,4,5,6\n").encode(), None, None),
    ("an empty field", "a.csv", (_mm(5) + "0.006,1,,3,4,5,6\n").encode(), None, None),
    ("no time column", "a.csv", _mm(header=H3.replace("t,", "s,", 1)).encode(), None, None),
    ("no trainee_z", "a.csv", _mm(header=H3.rsplit(",", 1)[0]).encode(), None, None),
    ("desired in part", "a.csv", _mm(header=H3 + ",desired_x,desired_y").encode(), None, None),
    ("one row", "a.csv", _mm(1).encode(), None, None),
    ("time NaN", "a.csv", (_mm(5) + "nan,1,2,3,4,5,6\n").encode(), None, None),
    ("time repeated", "a.csv", (_mm(5) + "0.004,1,2,3,4,5,6\n").encode(), None, None),
    ("time backwards", "a.csv", (_mm(5) + "0.002,1,2,3,4,5,6\n").encode(), None, None),
    ("expert NaN", "a.csv", (_mm(5) + "0.006,nan,2,3,4,5,6\n").encode(), None, None),
    ("trainee NaN in part", "a.csv", (_mm(5) + "0.006,1,2,3,nan,5,6\n").encode(), None, None),
    ("planar trainee NaN", "a.csv", ("# units: mm\nt,expert_x,expert_y,trainee_x,trainee_y\n"
                                     + _rows(5, 0.001, 5) + "0.006,1,2,nan,nan\n").encode(), None, None),
    ("desired infinite", "a.csv", (_mm(5, header=HD) + "0.006,1,2,3,4,5,6,inf,8,9\n").encode(), None, None),
    ("units undeclared, cm or mm", "a.csv", (H3 + "\n" + _rows(400, 0.01, 7, scale=1000.0)).encode(), None, None),
    ("units undeclared, none fits", "a.csv", (H3 + "\n" + _rows(400, 0.01, 7, scale=1e8)).encode(), None, None),
    ("unknown unit", "a.csv", ("# units: inch\n" + H3 + "\n" + _rows(5, 0.001, 7)).encode(), None, None),
    ("a gap", "a.csv", (_mm(5) + "0.5,1,2,3,4,5,6\n").encode(), None, None),
    ("not UTF-8", "a.csv", (b"# caf" + b"\xe9\n" + _mm(5).encode()), None, None),
    ("UTF-8 cut at the end", "a.csv", _mm(5).encode() + b"# \xe2\x82", None, None),
    ("units disagree", "a.csv", _mm(5).encode(), None, "cm"),
    ("a map to no column", "a.csv", _mm(5).encode(), "t=time", None),
    ("a line too long", "a.csv", (_mm(5) + "#" + "x" * (1 << 20) + "\n").encode(), None, None),
    ("not a csv", "a.txt", _mm(5).encode(), None, None),
    ("NUL padding at the end (an SD card after a power loss)", "a.csv", _mm(5).encode() + b"\x00" * 4096, None,
     None),
    ("a NUL inside a row", "a.csv", (_mm(5) + "0.006,1,2,3,4,5,6\x00,7\n").encode(), None, None),
    ("empty names twice (trailing commas of a spreadsheet)", "a.csv",
     ("# units: mm\n" + H3 + ",,,\n" + "".join(f"0.00{k},1,2,3,4,5,6,,,\n" for k in range(5))).encode(), None,
     None),
    ("two unnamed columns first (an index column)", "a.csv",
     ("# units: mm\n,," + H3 + "\n" + "".join(f"{k},{k},0.00{k},1,2,3,4,5,6\n" for k in range(5))).encode(), None,
     None),
    ("a comment after a row's numbers", "a.csv", (_mm(5) + "0.006,1,2,3,4,5,6 # ok\n").encode(), None, None),
    ("a no-break space before a number", "a.csv", (_mm(5) + "0.006,\u00a01,2,3,4,5,6\n").encode(), None, None),
    ("tab-separated", "a.csv", ("# units: mm\n" + H3 + "\n" + "0\t0\t0\t1\t0\t0\t1\n" * 3).encode(), None, None),
    ("a quote in a field", "a.csv", (_mm(5) + "0.006,3'4,2,3,4,5,6\n").encode(), None, None),
    ("a unit with a no-break space", "a.csv", ("# units: mm\u00a0\n" + H3 + "\n" + _rows(5, 0.001, 7)).encode(), None,
     None),
    ("a byte-order mark in the middle (two files joined)", "a.csv",
     (_mm(5) + "\ufeff0.006,1,2,3,4,5,6\n").encode(), None, None),
    ("shorter than two samples", "a.csv", (H3 + "\n0,0,0,0,0,0,0\n0.0004,0,0,0,0,0,0\n").encode(), None, None),
    ("every trainee row missing", "a.csv",
     ("# units: m\n" + H3 + "\n" + "".join(f"0.00{k},0,0,0,nan,nan,nan\n" for k in range(5))).encode(), None,
     None),
    ("a map with a trailing comma", "a.csv", _mm(5).encode(), "t=time,", None),
    ("units twice, then a long line", "a.csv",
     ("# units: mm\n# units: cm\n#" + "x" * (1 << 20) + "\n" + H3 + "\n" + _rows(5, 0.001, 7)).encode(), None,
     None),
]

ACCEPTED = [
    ("planar at 250 Hz", "a.csv", ("# units: mm\nt,expert_x,expert_y,trainee_x,trainee_y\n"
                                   + _rows(40, 0.004, 5, scale=1000.0)).encode(), None, None),
    ("desired at 1 kHz", "a.csv", _mm(30, header=HD).encode(), None, None),
    ("BOM, CRLF, blank lines and comments between rows", "a.csv",
     b"\xef\xbb\xbf" + _mm(12).replace("\n", "\r\n").replace("0.005,", "\r\n# a note\r\n0.005,").encode(), None,
     None),
    ("old Mac line breaks", "a.csv", _mm(12).replace("\n", "\r").encode(), None, None),
    ("missing trainee samples at 500 Hz", "a.csv",
     (_mm(8, 0.002) + "0.016,1,2,3,nan,nan,nan\n0.018,1,2,3,nan,nan,nan\n0.02,1,2,3,4,5,6\n0.022,1,2,3,4,5,6\n")
     .encode(), None, None),
    ("time column and a map", "a.csv",
     _mm(10, header="time,ex,expert_y,expert_z,trainee_x,trainee_y,trainee_z").encode(), "expert_x=ex", None),
    ("a header over 4 KB", "a.csv", _mm(10, header=H3 + "".join(f",extra_column_{k:04d}" for k in range(400)))
     .encode(), None, None),
    ("metres undeclared", "a.csv", (H3 + "\n" + _rows(400, 0.01, 7)).encode(), None, None),
    ("units given", "a.csv", (H3 + "\n" + _rows(400, 0.01, 7, scale=1000.0)).encode(), None, "mm"),
    ("a map with blanks, a name given twice", "a.csv", _mm(10, header="time,ex,expert_y,expert_z,trainee_x,trainee_y,"
                                                               "trainee_z").encode(),
     " t=nope, expert_x = ex,t=time", None),
    ("uneven time stamps", "a.csv", ("# units: m\n" + H3 + "\n0,0,0,0,0,0,0\n0.0013,0.001,0,0,0.002,0,0\n"
                                     "0.0021,0.002,0,0,0.001,0,0\n0.0049,0.004,0.001,0,0.003,0.002,0.001\n").encode(),
     None, None),
]
