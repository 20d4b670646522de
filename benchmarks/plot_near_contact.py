"""Near-contact behaviour of the Coulomb kernels; writes docs/figures/near_contact.png.

Run: python benchmarks/plot_near_contact.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from hrqp import coulomb as cm

OUT = Path(__file__).resolve().parents[1] / "docs" / "figures" / "near_contact.png"


def main() -> None:
    gaps = np.logspace(-8, 0, 120)
    link_a, link_b = np.array([[-0.5, 0.0, 0.0]]), np.array([[0.5, 0.0, 0.0]])
    # unit link, unit total charges (λ = 1); everything at separation `gap` along z
    e_point, f_point, e_par, f_par, e_cross, f_cross = [], [], [], [], [], []
    half = 50.0  # long crossing lines, λ = 1
    cross_a, cross_b = np.array([[-half, 0.0, 0.0]]), np.array([[half, 0.0, 0.0]])
    u = np.array([np.cos(np.pi / 3), np.sin(np.pi / 3), 0.0])
    for g in gaps:
        up = np.array([0.0, 0.0, g])
        r = cm.point_segment_energy(link_a, link_b, [1.0], up[None], [1.0])
        e_point.append(r.value)
        f_point.append(-(r.grad_start + r.grad_end)[0, 2])
        r = cm.segment_segment_energy(link_a, link_b, [1.0], link_a + up, link_b + up, [1.0])
        e_par.append(r.value)
        f_par.append(-(r.grad_start + r.grad_end)[0, 2])
        r = cm.segment_segment_energy(
            cross_a, cross_b, [2 * half], (-half * u + up)[None], (half * u + up)[None], [2 * half]
        )
        e_cross.append(r.value)
        f_cross.append(-(r.grad_start + r.grad_end)[0, 2])
    limit = 2 * np.pi / np.sin(np.pi / 3)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ax1.semilogx(gaps, e_point, label="point charge over unit link (≈ -2 ln d)")
    ax1.semilogx(gaps, e_par, label="parallel unit links (≈ -2 ln d)")
    ax1.semilogx(gaps, np.array(e_cross) - e_cross[0], label="crossing long lines, 60° (shifted)")
    ax1.set_xlabel("separation d")
    ax1.set_ylabel("energy  [k λ² L]")
    ax1.set_title("energy: log barrier vs finite")
    ax1.legend(fontsize=8)
    ax2.loglog(gaps, np.abs(f_point), label="point over link (∝ 2/d)")
    ax2.loglog(gaps, np.abs(f_par), label="parallel links (∝ 2/d)")
    ax2.loglog(gaps, np.abs(f_cross), label="crossing lines")
    ax2.axhline(limit, color="k", ls=":", label="2π k λ1 λ2 / sin 60°")
    ax2.set_xlabel("separation d")
    ax2.set_ylabel("|repulsive force|")
    ax2.set_title("force: unbounded vs bounded")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=120)
    print(f"wrote {OUT}")
    print(f"crossing force at d=1e-8: {abs(f_cross[0]):.6f}, 2π/sin60° = {limit:.6f}")
    print(f"crossing energy at d=1e-8: {e_cross[0]:.6f} (finite)")


if __name__ == "__main__":
    main()
