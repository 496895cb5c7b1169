"""Offline fit of the heater element model to digitised Ceramicx FTE-500 curves.

C_h dtheta/dt = P - a (theta^4 - Ta^4) - b (theta - Ta)

Steady points fix (a, b) by linear least squares (relative residuals in power); the heat-up and
cool-down points then fix C_h (1-D search on relative temperature-rise error).
Run: python crates/sheet_sim/tools/fit_heater.py  -> prints a, b, C_h and the residuals.
The numbers are copied into HeaterConfig::default() in src/config.rs.
"""
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar

K = 273.15
TA = 21.0 + K
steady = np.array([[150, 272], [250, 350], [400, 478], [500, 515]], float)
heat = np.array([[93, 303], [214, 448], [274, 482], [530, 515]], float)  # from 21.7 C at 500 W
cool = np.array([[116, 325], [211, 233], [376, 143], [874, 50]], float)  # from 507 C at 0 W

th = steady[:, 1] + K
P = steady[:, 0]
A = np.stack([th**4 - TA**4, th - TA], 1) / P[:, None]
a, b = np.linalg.lstsq(A, np.ones(len(P)), rcond=None)[0]


def sim(C, th0, p, t):
    f = lambda _t, x: [(p - a * (x[0] ** 4 - TA**4) - b * (x[0] - TA)) / C]
    return solve_ivp(f, (0, t.max()), [th0 + K], t_eval=t, rtol=1e-10, atol=1e-8).y[0] - K


def cost(C):
    eh = (sim(C, 21.7, 500.0, heat[:, 0]) - heat[:, 1]) / (heat[:, 1] - 21.7)
    ec = (sim(C, 507.0, 0.0, cool[:, 0]) - cool[:, 1]) / (cool[:, 1] - 21.0)
    return float(np.sum(eh**2) + np.sum(ec**2))


C = minimize_scalar(cost, bounds=(50, 500), method="bounded").x
print(f"a = {a:.6e} W/K^4, b = {b:.6f} W/K, C_h = {C:.3f} J/K")
for p, t in steady:
    from scipy.optimize import brentq
    s = brentq(lambda x: p - a * (x**4 - TA**4) - b * (x - TA), TA, 2000) - K
    print(f"steady {p:5.0f} W: model {s:6.1f} C, curve {t:5.1f} C, err {100*(s-t)/t:+.2f} %")
for name, th0, p, pts in [("heat", 21.7, 500.0, heat), ("cool", 507.0, 0.0, cool)]:
    m = sim(C, th0, p, pts[:, 0])
    for (t, y), yy in zip(pts, m):
        print(f"{name} t={t:4.0f} s: model {yy:6.1f} C, curve {y:5.1f} C, err {100*(yy-y)/y:+.2f} %")
