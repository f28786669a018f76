"""The speed tables and the speed chart of `benchmark.py`'s stored results (benchmark.json).

    python experiments/benchmark.py --table      # every table (docs/benchmarks.md)
    python experiments/benchmark.py --summary    # the README's table, and speed.png

`table` gives each part's full table; `summary` one small table of the jobs a user compares
(each row jaxsph beside the reference measured in the same run); `speed_chart` the dam
break's simulated seconds per wall second of every code and method at both resolutions.
"""

from __future__ import annotations

import jaxsph as js
from _common import pyplot, save_figure


def memory_words(row) -> str:
    return f"{row['peak_rss_bytes'] / 2**30:.2f} GiB ({row['peak_rss_bytes'] / row['particles'] / 1e3:.1f} kB/particle)"


def table(data) -> str:
    """The README's speed tables (Markdown) from benchmark.json: the throughput of the
    Taylor–Green loop and of sweeps, the dam breaks' wall time and memory, and a fresh
    script's start (each table one run of its part)."""
    info = data["info"]
    rows = ["| case | particles | M particle-steps/s (warm runs) | ns per particle-step | steps alone, M/s "
            "| numba step, M/s (before, after) | jaxsph / numba (warm runs) | jaxsph / numba (steps alone) "
            "| list regrowths in a run | fixed cost of a call | compiling |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in data.get("taylor_green", []):
        alone = f"{r['step_particle_steps_per_s'] / 1e6:.2f}" if "step_particle_steps_per_s" in r else "–"
        bracket = r.get("numba_particle_steps_per_s_before_after")
        drift = f" ({bracket[0] / 1e6:.2f}, {bracket[1] / 1e6:.2f})" if bracket else ""
        numba = ("– | – | –" if "ratio_to_numba" not in r else
                 f"{r['numba_particle_steps_per_s'] / 1e6:.2f}{drift} | {r['ratio_to_numba']:.2f} | "
                 + (f"{r['step_ratio_to_numba']:.2f}" if "step_ratio_to_numba" in r else "–"))
        overhead = f"{r['call_overhead_s']:.2f} s" if "call_overhead_s" in r else "–"
        rows.append(f"| Taylor–Green 2D, seed physics, nx = {r['nx']}, {r['dtype']}, {r['steps']} steps | "
                    f"{r['particles']:,} | {r['particle_steps_per_s'] / 1e6:.2f} | {r['ns_per_particle_step']:.0f} | "
                    f"{alone} | {numba} | {r.get('neighbor_regrowths', '–')} | {overhead} | "
                    f"{r['compile_time_s']:.1f} s |")
    sweeps = ["| case | particles | M member-particle-steps/s | solo runs of the same members | compiling |",
              "| --- | --- | --- | --- | --- |"]
    for r in data.get("sweep", []):
        width = "" if r["vectorize"] == "default" else f", vectorize = {r['vectorize']}"
        sweeps.append(f"| sweep of {r['members']} Taylor–Green members (nx = {r['nx']}{width}), per member | "
                      f"{r['particles']:,} | {r['member_particle_steps_per_s'] / 1e6:.2f} | "
                      f"{r['solo_particle_steps_per_s'] / 1e6:.2f} | {r['compile_time_s']:.1f} s |")
    dams = ["| case | particles | M particle-steps/s | wall time | compiling | peak memory | numba step (2D, nx = 200) right after, M/s |",
            "| --- | --- | --- | --- | --- | --- | --- |"]

    def reference(r):
        value = r.get("numba_nx200_particle_steps_per_s")
        return "–" if value is None else f"{value / 1e6:.2f}"

    for r in data.get("dam_break", []):
        if "T_end" in r:
            setting = ("defaults" if r["cfl"] == 0.125 and r["skin"] == js.neighbors.SKIN[2]
                       else f"cfl {r['cfl']}, skin {r['skin']} h")
            runs = ", ".join(f"{w:.1f}" for w in r["wall_time_s_runs"])
            dams.append(f"| dam break 2D, dx = a/{round(1 / r['dx_over_a'])}, to T = {r['T_end']:g}, {setting} | "
                        f"{r['particles']:,} | {r['particle_steps_per_s'] / 1e6:.2f} | {r['wall_time_s']:.1f} s "
                        f"(median of {runs} s, fresh processes) | {r['compile_time_s']:.1f} s | {memory_words(r)} | {reference(r)} |")
            if "numba_same_scheme" in r:
                ref = r["numba_same_scheme"]
                runs = ", ".join(f"{w:.1f}" for w in ref["wall_time_s_runs"])
                dams.append(f"| the same run in hand-written numba (`numba_dam_break.py`: the same scheme and step "
                            f"rule, {ref['steps']:,} steps against {r['steps']:,}, front {ref['front']:.2f} a against "
                            f"{r['front']:.2f} a) | {ref['particles']:,} | {ref['particle_steps_per_s'] / 1e6:.2f} | "
                            f"{ref['wall_time_s']:.1f} s (median of {runs} s) | its compilation excluded | – | – |")
        else:
            dams.append(f"| dam break 3D, dx = a/{round(1 / r['dx_over_a'])}, cubic spline | {r['particles']:,} | "
                        f"{r['particle_steps_per_s'] / 1e6:.2f} | – | – | {memory_words(r)} | {reference(r)} |")
    tgv3 = ["| case | particles | M particle-steps/s | list regrowths in a run | compiling | peak memory "
            "| numba step (2D, nx = 200) right after, M/s |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    # Rows stored without the skin they ran with, or with another one, are not the code's.
    for r in (r for r in data.get("taylor_green_3d", []) if r.get("skin") == js.neighbors.SKIN[3]):
        tgv3.append(f"| Taylor–Green 3D, seed physics, nx = {r['nx']} | {r['particles']:,} | "
                    f"{r['particle_steps_per_s'] / 1e6:.2f} | {r.get('neighbor_regrowths', '–')} | "
                    f"{r['compile_time_s']:.1f} s | {memory_words(r)} | {reference(r)} |")
    if len(tgv3) == 2:
        tgv3 = ["(no rows at the current default skin: run `--only taylor_green_3d`)"]
    startup = ""
    if "startup" in data:
        r = data["startup"]
        runs = ", ".join(f"{t:.2f}" for t in r["import_s_runs"])
        startup = ("\n\nA fresh script (`--only startup`, medians of three fresh processes):\n\n"
                   "| import jaxsph | first `simulate` (default Taylor–Green, nx = 50) | its compiling | compilations "
                   "| a full `import jax_md` afterwards |\n| --- | --- | --- | --- | --- |\n"
                   f"| {r['import_s']:.2f} s ({runs} s) | {r['first_simulate_s']:.2f} s | {r['compile_s']:.2f} s | "
                   f"{r['compilations']} | {r['import_jax_md_after_s']:.2f} s |")
    splash = ""
    if "splishsplash" in data:
        ours, theirs = data["splishsplash"]["jaxsph"], data["splishsplash"]["splishsplash"]
        runs = ", ".join(f"{w:.1f}" for w in ours["wall_time_s_runs"])
        lines = ["| code, method, time step | particles (fluid + walls) | steps | wall time | simulated s per wall s "
                 "| M particle-steps/s | every fluid particle in the tank | front at t = 1 s |",
                 "| --- | --- | --- | --- | --- | --- | --- | --- |",
                 f"| jaxsph `dam_break(dx=1/33)` defaults (δ-SPH, Wendland h = 3·dx, adaptive dt "
                 f"{ours['dt_min']:.3g}–{ours['dt_max']:.3g} s) | {ours['fluid']:,} + {ours['particles'] - ours['fluid']:,} "
                 f"| {ours['steps']:,} | {ours['wall_time_s']:.1f} s (median of {runs} s, fresh processes; "
                 f"{ours['compile_time_s']:.1f} s compiling) | {ours['simulated_s_per_wall_s']:.3f} "
                 f"({ours['simulated_s_per_wall_s_after_compile']:.3f} after compiling) | "
                 f"{ours['particle_steps_per_s'] / 1e6:.2f} | {'yes' if ours['inside'] else 'no'} | {ours['front']:.2f} a |"]
        for r in theirs:
            step = f"dt = {r['dt']:.3g} s (jaxsph's mean)" if r["dt"] else f"its CFL rule (cflFactor 0.5), dt ≤ {r['dt_max']:.3g} s"
            runs = ", ".join(f"{w:.1f}" for w in r["steps_wall_s_runs"])
            lines.append(f"| SPlisHSPlasH {r['method']} (cubic spline, support 2·dx), {step} | {r['fluid']:,} + "
                         f"{r['boundary']:,} | {r['steps']:,} | {r['steps_wall_s']:.1f} s (median of {runs} s) | "
                         f"{r['simulated_s_per_wall_s']:.3f} | {r['particle_steps_per_s'] / 1e6:.2f} | "
                         f"{'yes' if r['inside'] else 'no'} | {r['front']:.2f} a |")
        if "numba_same_scheme" in data["splishsplash"]:
            ref = data["splishsplash"]["numba_same_scheme"]
            runs = ", ".join(f"{w:.1f}" for w in ref["wall_time_s_runs"])
            lines.append(f"| jaxsph's scheme in hand-written numba (`numba_dam_break.py`, its compilation excluded) | "
                         f"{ref['fluid']:,} + {ref['particles'] - ref['fluid']:,} | {ref['steps']:,} | "
                         f"{ref['wall_time_s']:.1f} s (median of {runs} s) | {ref['simulated_s_per_wall_s']:.3f} | "
                         f"{ref['particle_steps_per_s'] / 1e6:.2f} | {'yes' if ref['inside'] else 'no'} | "
                         f"{ref['front']:.2f} a |")
        incompressible = ["| dx | code, method | particles (fluid + walls) | steps (mean dt) | wall time "
                          "| simulated s per wall s | solver iterations per step (density, divergence) "
                          "| mean compression at t = 1 s | every fluid particle in the tank | front at t = 1 s |",
                          "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for entry in data["splishsplash"].get("dfsph", []):
            n = entry["n"]
            for key in ("jaxsph", "jaxsph_wcsph"):
                if key not in entry:
                    continue
                r = entry[key]
                runs = ", ".join(f"{w:.1f}" for w in r["wall_time_s_runs"])
                solver = r.get("solver")
                counts = ("–" if not solver else f"{solver['density_iterations_mean']:.1f} (≤ "
                          f"{solver['density_iterations_max']}), {solver['divergence_iterations_mean']:.1f}")
                method = "DFSPH (`scheme=\"dfsph\"`)" if r["scheme"] == "dfsph" else "WCSPH (defaults)"
                incompressible.append(
                    f"| a/{n} | jaxsph {method} | {r['fluid']:,} + {r['particles'] - r['fluid']:,} | {r['steps']:,} "
                    f"({r['t_end_s'] / r['steps']:.2g} s) | {r['wall_time_s']:.1f} s ({runs}; {r['compile_time_s']:.1f} s "
                    f"compiling) | {r['simulated_s_per_wall_s']:.3g} ({r['simulated_s_per_wall_s_after_compile']:.3g} "
                    f"after compiling) | {counts} | {100 * r['mean_compression']:.3f} % | "
                    f"{'yes' if r['inside'] else 'no'} | {r['front']:.3f} a |")
            r = entry["splishsplash"]
            runs = ", ".join(f"{w:.1f}" for w in r["steps_wall_s_runs"])
            incompressible.append(
                f"| a/{n} | SPlisHSPlasH DFSPH | {r['fluid']:,} + {r['boundary']:,} | {r['steps']:,} "
                f"({r['t_end_s'] / r['steps']:.2g} s) | {r['steps_wall_s']:.1f} s ({runs}; steps only) | "
                f"{r['simulated_s_per_wall_s']:.3g} | – | {100 * r.get('mean_compression', float('nan')):.3f} % | "
                f"{'yes' if r['inside'] else 'no'} | {r['front']:.3f} a |")
        dfsph = ("" if len(incompressible) == 2 else
                 "\n\nThe incompressible schemes, same run: jaxsph's DFSPH (`dam_break(scheme=\"dfsph\")`, three "
                 "fresh processes each, median) and SPlisHSPlasH's DFSPH (its defaults: 0.01 % density error, "
                 "0.1 % divergence error, CFL factor 0.5, dt ≤ 0.005 s; median of three runs of its steps), with "
                 "jaxsph's WCSPH at a/100 (one run). The compression is the fluid's mean max(ρ/ρ0 − 1, 0):\n\n"
                 + "\n".join(incompressible))
        splash = ("\n\nAgainst SPlisHSPlasH (`--only splishsplash --splash-python PYTHON`, PYTHON an interpreter "
                  "with `pysplishsplash`): the dam break at dx = a/33 to t = 1 s, through the far-wall impact, "
                  "SPlisHSPlasH's WCSPH with jaxsph's Tait stiffness B = ρ0c0²/7 (the same sound speed; it "
                  "clamps ρ at ρ0, so its fluid is never in tension; one layer of boundary particles, "
                  "no viscosity), 2 OpenMP threads, the median of three runs of its steps:\n\n" + "\n".join(lines)
                  + dfsph)
    own = ""
    if "dfsph" in data:
        d = data["dfsph"]
        r2, r3 = d["dam_break_2d"], d["dam_break_3d"]
        runs = ", ".join(f"{w:.1f}" for w in r2["wall_time_s_runs"])
        own = ("\n\nDFSPH's own cases (`--only dfsph`):\n\n| case | particles | steps | wall time | solver iterations "
               "per step (density, divergence) | M particle-steps/s | peak memory |\n| --- | --- | --- | --- | --- | --- | --- |\n"
               f"| dam break 2D, dx = a/{round(1 / r2['dx_over_a'])}, to T = {r2['T_end']:g} | {r2['particles']:,} | "
               f"{r2['steps']:,} | {r2['wall_time_s']:.1f} s (median of {runs} s, fresh processes; "
               f"{r2['compile_time_s']:.1f} s compiling) | {r2['solver']['density_iterations_mean']:.1f}, "
               f"{r2['solver']['divergence_iterations_mean']:.1f} | {r2['particle_steps_per_s'] / 1e6:.2f} | {memory_words(r2)} |\n"
               f"| dam break 3D, dx = a/{round(1 / r3['dx_over_a'])}, to t = {r3['t_end_s']:g} s | {r3['particles']:,} | "
               f"{r3['steps']:,} | {r3['wall_time_s']:.1f} s ({r3['compile_time_s']:.1f} s compiling) | "
               f"{r3['solver']['density_iterations_mean']:.1f}, {r3['solver']['divergence_iterations_mean']:.1f} | "
               f"{r3['particle_steps_per_s'] / 1e6:.3f} | {memory_words(r3)} |")
    if "dfsph_gradient_memory" in data:
        d = data["dfsph_gradient_memory"]
        imp, unr = d["implicit"], d["unrolled"]
        own += (f"\n\nThe gradient of a {imp['steps']:,}-step DFSPH rollout (`--only memory`: dam break, "
                f"{imp['particles']:,} particles, a block of {imp['save_every']} steps per checkpoint) needs "
                f"{imp['temp_bytes']['checkpoint'] / 2**20:.1f} MiB of temporary memory with the while-loop solves "
                f"differentiated implicitly ({imp['temp_bytes']['no_checkpoint'] / 2**20:.1f} MiB without "
                f"checkpointing) and {unr['temp_bytes']['checkpoint'] / 2**20:.1f} MiB with "
                f"{unr['solver_iterations']} iterations per solve unrolled "
                f"({unr['temp_bytes']['no_checkpoint'] / 2**20:.1f} MiB).")
    split = ""
    if data.get("split"):
        lines = ["| case | particles | devices | rows per device (owned + 2 halos) | M particle-steps/s | on one "
                 "device | rate ratio | buffers per device | on one device |", "| --- | --- | --- | --- | --- | --- "
                 "| --- | --- | --- |"]
        for r in data["split"]:
            one = r.get("one")
            lines.append(
                f"| {r['scene'].replace('_', ' ')} nx = {r['nx']} | {r['particles']:,} | {r['devices']} | "
                f"{r['owned_rows']:,} + 2 × {r['halo_rows']:,} | {r['split']['particle_steps_per_s'] / 1e6:.3f} | "
                + (f"{one['particle_steps_per_s'] / 1e6:.3f} | {r['rate_ratio']:.2f} | " if one else "– | – | ")
                + f"{r['split']['total_bytes'] / 2**20:,.0f} MiB | "
                + (f"{one['total_bytes'] / 2**20:,.0f} MiB |" if one else "– |"))
        split = ("\n\nOne run on two devices (`--only split`: two fake CPU devices of this machine's two cores, "
                 "warm chunks of 20 fixed steps in 2D and 2 in 3D, the best of three alternated with one device's in "
                 "the same process; a split chunk starts with the migration and rebuild that every frame interval of "
                 "a split run starts with; buffers: XLA's arguments, outputs and temporaries of the compiled loop per "
                 "device; the 3D case has the seed physics and no one-device run beside it):\n\n"
                 + "\n".join(lines))
    machine = f"{info['cpus']} CPU cores ({info['machine']}, JAX {info['jax']}, backend {info['backend']})"
    return (f"On {machine}; each table is one run of its part of `python experiments/benchmark.py` "
            "(stored in `experiments/results/benchmark.json`). 2D Taylor–Green (`--only taylor_green`): warm "
            "runs of the same scene (the median of three; each call after the first takes the list the call "
            "before allocated at the same positions; the fixed cost of a call, from runs of half the steps, is "
            "included in the rate and given apart; the steps alone are the long runs' steps beyond the "
            "short runs' over the difference of their times, so that the fixed cost cancels as it does in "
            "the numba step's own rate), and the hand-written numba step of the same physics (`limit_numba.py`) "
            "run right before and right after each size (the geometric mean of the two, each in brackets):\n\n"
            + "\n".join(rows)
            + "\n\nSweeps (`--only sweep`): warm runs of the compiled loop, compilation apart:\n\n"
            + "\n".join(sweeps)
            + "\n\nThe dam breaks (`--only dam_break`: a cold `simulate` call per fresh process, every "
            "first-call cost included), with the process's peak memory and, as this machine's speed in the "
            "same run, the numba step at nx = 200 run right after each row; the default 2D run is followed by the "
            "same scene in a hand-written numba step of the same scheme (`experiments/numba_dam_break.py`, "
            "three runs):\n\n" + "\n".join(dams)
            + "\n\n3D Taylor–Green (`--only taylor_green_3d`: warm steps, the medians of three runs of N and "
            "of 2N steps, a fresh process per size), with the process's peak memory and the numba step run "
            "right after each size:\n\n" + "\n".join(tgv3) + startup + splash + own + split)


def _find(rows, **match):
    """The first stored row whose fields equal ``match`` (None if there is none)."""
    return next((r for r in rows if all(r.get(k) == v for k, v in match.items())), None)


def _dam_break_rates(data) -> dict:
    """Simulated seconds per wall second of the dam break to t = 1 s, per resolution (a/dx)
    and code: ``{n: {label: (rate, rate after compiling or None)}}``, from the SPlisHSPlasH part."""
    splash = data.get("splishsplash")
    if not splash:
        return {}
    rates = {33: {}}
    ours = splash["jaxsph"]
    rates[33]["jaxsph WCSPH"] = (ours["simulated_s_per_wall_s"], ours["simulated_s_per_wall_s_after_compile"])
    for entry in splash.get("dfsph", []):
        n = entry["n"]
        rates.setdefault(n, {})
        for key, label in (("jaxsph", "jaxsph DFSPH"), ("jaxsph_wcsph", "jaxsph WCSPH")):
            if key in entry:
                r = entry[key]
                rates[n][label] = (r["simulated_s_per_wall_s"], r["simulated_s_per_wall_s_after_compile"])
        rates[n]["SPlisHSPlasH DFSPH"] = (entry["splishsplash"]["simulated_s_per_wall_s"], None)
    own_rule = _find(splash["splishsplash"], dt=0.0)
    if own_rule:
        rates[33]["SPlisHSPlasH WCSPH"] = (own_rule["simulated_s_per_wall_s"], None)
    if "numba_same_scheme" in splash:
        rates[33]["jaxsph's WCSPH in numba"] = (splash["numba_same_scheme"]["simulated_s_per_wall_s"], None)
    return rates


def summary(data) -> str:
    """The README's speed table: one row per job a user compares, jaxsph beside the reference
    measured in the same run of its part (the full tables: `table`)."""
    lines = ["| job | jaxsph | beside it, in the same run |", "| --- | --- | --- |"]
    tg = _find(data.get("taylor_green", []), nx=200, dtype="float32")
    if tg and "ratio_to_numba" in tg:
        lines.append(f"| 2D Taylor–Green step, seed physics, {tg['particles']:,} particles, float32 "
                     f"(M particle-steps/s) | {tg['particle_steps_per_s'] / 1e6:.2f} | hand-written numba step "
                     f"(`limit_numba.py`) {tg['numba_particle_steps_per_s'] / 1e6:.2f}: jaxsph at "
                     f"{tg['ratio_to_numba']:.2f} of it |")
    sw = _find(data.get("sweep", []), members=16, vectorize="default")
    if sw:
        lines.append(f"| a sweep of {sw['members']} Taylor–Green members, {sw['particles']:,} particles each, one "
                     f"program (M member-particle-steps/s) | {sw['member_particle_steps_per_s'] / 1e6:.2f} | the "
                     f"same members as solo runs {sw['solo_particle_steps_per_s'] / 1e6:.2f} |")
    tg3 = _find(data.get("taylor_green_3d", []), nx=100)
    if tg3:
        lines.append(f"| 3D Taylor–Green, seed physics, {tg3['particles']:,} particles (M particle-steps/s; "
                     f"peak memory) | {tg3['particle_steps_per_s'] / 1e6:.2f}; {memory_words(tg3)} | – |")
    dam = _find(data.get("dam_break", []), T_end=3.0, cfl=0.125)
    dfsph = data.get("dfsph", {}).get("dam_break_2d")
    if dam:
        ref = dam.get("numba_same_scheme")
        beside = "–" if not ref else (f"the same scheme in hand-written numba {ref['wall_time_s']:.1f} s "
                                      "(its compilation excluded)")
        lines.append(f"| 2D dam break, dx = a/50, to T = 3, a fresh process, WCSPH (wall time, compiling "
                     f"included) | {dam['wall_time_s']:.1f} s | {beside} |")
    if dfsph:
        lines.append(f"| the same with DFSPH (`--only dfsph`) | {dfsph['wall_time_s']:.1f} s | – |")
    for n, codes in sorted(_dam_break_rates(data).items()):
        mine = "; ".join(f"{label[7:]} {rate:.3g} ({after:.3g} after compiling)"
                         for label, (rate, after) in codes.items() if label.startswith("jaxsph ") and after)
        theirs = "; ".join(f"{label} {rate:.3g}" for label, (rate, _) in codes.items()
                           if not label.startswith("jaxsph "))
        lines.append(f"| dam break, dx = a/{n}, to t = 1 s (simulated s per wall s) | {mine} | {theirs} |")
    return "\n".join(lines)


def speed_chart(data, path: str):
    """The dam break's simulated seconds per wall second at each stored resolution, one bar
    per code and method (jaxsph's with its compiling included, a tick after compiling)."""
    rates = _dam_break_rates(data)
    if not rates:
        return None
    plt = pyplot()
    fig, axes = plt.subplots(1, len(rates), figsize=(6.0 * len(rates), 3.0), squeeze=False)
    for ax, (n, codes) in zip(axes[0], sorted(rates.items())):
        labels = list(codes)
        values = [codes[k][0] for k in labels]
        colours = ["tab:blue" if k.startswith("jaxsph ") else "tab:gray" for k in labels]
        ax.barh(range(len(labels)), values, color=colours)
        for i, k in enumerate(labels):
            after = codes[k][1]
            if after:
                ax.plot([after, after], [i - 0.4, i + 0.4], color="k", lw=1.5)
        ax.set_yticks(range(len(labels)), labels)
        ax.invert_yaxis()
        for i, value in enumerate(values):
            ax.annotate(f"{value:.3g}", (value, i), xytext=(3, 0), textcoords="offset points", va="center",
                        fontsize=8)
        ax.set_xlim(0, 1.25 * max(max(values), max(a or 0 for _, a in codes.values())))
        ax.set_xlabel("simulated s per wall s (bar: compiling included; tick: after it)", fontsize=9)
        ax.set_title(f"dam break to t = 1 s, dx = a/{n}, 2 CPU threads", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)
