"""Independent reference values for fisheye_640x480.txt: the OCamCalib toolbox's C functions
(cam2world, world2cam from ocam_functions.cpp) transcribed literally, including its power-sum
polynomial evaluation. Regenerate with: python3 tests/data/ocam/hand_values.py"""
import math
import pathlib

here = pathlib.Path(__file__).parent
lines = [l for l in (here / "fisheye_640x480.txt").read_text().splitlines() if l.strip() and not l.startswith("#")]
ss = [float(v) for v in lines[0].split()[1:]]
invpol = [float(v) for v in lines[1].split()[1:]]
xc, yc = (float(v) for v in lines[2].split())
c, d, e = (float(v) for v in lines[3].split())


def cam2world(row, col):
    invdet = 1.0 / (c - d * e)
    xp = invdet * ((row - xc) - d * (col - yc))
    yp = invdet * (-e * (row - xc) + c * (col - yc))
    r = math.sqrt(xp * xp + yp * yp)
    zp, r_i = ss[0], 1.0
    for a in ss[1:]:
        r_i *= r
        zp += r_i * a
    invnorm = 1.0 / math.sqrt(xp * xp + yp * yp + zp * zp)
    return [invnorm * xp, invnorm * yp, invnorm * zp]


def world2cam(x, y, z):
    norm = math.sqrt(x * x + y * y)
    if norm == 0:
        return [xc, yc]
    theta = math.atan(z / norm)
    rho, t_i = invpol[0], 1.0
    for p in invpol[1:]:
        t_i *= theta
        rho += t_i * p
    u, v = x / norm * rho, y / norm * rho
    return [u * c + v * d + xc, u * e + v + yc]


pixels = [[xc, yc], [0.0, 0.0], [479.0, 639.0], [100.0, 500.0], [240.5, 10.25], [400.0, 320.0]]
points = [[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [0.3, -0.4, -0.2], [-2.0, 1.5, 0.1], [0.1, 0.2, -3.0]]
rows = ["# kind inputs... -> outputs... (repr floats)"]
rows += ["cam2world " + " ".join(repr(v) for v in p + cam2world(*p)) for p in pixels]
rows += ["world2cam " + " ".join(repr(v) for v in q + world2cam(*q)) for q in points]
(here / "hand_values.txt").write_text("\n".join(rows) + "\n")
