"""Reference values from the thesis (SPEC §9) that are not per-variant scenario data."""

#: Table 3.7: controller runtime per step [ms], rows (controller, Nu), columns N = 8..11.
TABLE_3_7_N = (8, 9, 10, 11)
TABLE_3_7_MS = {
    ("MPC-RNN", 1): (7.8, 7.9, 8.7, 9.7),
    ("NMPC", 1): (64.9, 91.2, 117.0, 130.1),
    ("MPC-RNN", 3): (8.2, 8.4, 9.0, 11.0),
    ("NMPC", 3): (316.8, 355.0, 543.2, 993.2),
    ("MPC-RNN", 5): (10.3, 11.1, 11.3, 12.5),
    ("NMPC", 5): (2069.1, 2196.4, 2200.5, 2370.5),
}
#: Table 4.11: E4.2 controller runtime per step [ms] (ranges over G4-G6).
TABLE_4_11_MS = {"FT-NMPC": (4210.0, 4850.0), "AFT MPC-RNN": (15.2, 16.7)}
#: Table 3.5: E3.1 controller runtime per step [ms].
TABLE_3_5_MS = {"LMPC": 0.2, "NMPC": 91.2, "MPC-RNN": 7.9}
