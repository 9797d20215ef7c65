"""Rendered spheres: one image per (light, panel), titled, light angles and exposure shown."""

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.image import AxesImage

from bayesbrdf.plots import plot_spheres
from bayesbrdf.plots.spheres import sphere_titles


def panels(fig):
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.get_visible()]


def test_one_labelled_image_per_light_and_panel(make_rendering):
    r = make_rendering()
    fig = plot_spheres(r)
    assert isinstance(fig, Figure)
    axes = panels(fig)
    assert len(axes) == 2 * 3
    imgs = r.images()
    for k, ax in enumerate(axes):
        (im,) = [a for a in ax.get_children() if isinstance(a, AxesImage)]
        np.testing.assert_allclose(im.get_array(), imgs[r.panels[k % 3]][k // 3])
        assert ax.get_xlabel() == "x (sphere radii)"
    assert axes[0].get_ylabel().startswith("light θ = 45°, φ = 0°")
    assert axes[3].get_ylabel().startswith("light θ = 30°, φ = 90°")
    titles = [ax.get_title() for ax in axes[:3]]
    assert titles == ["measured (synthetic:x)", "model: posterior mean",
                      "posterior sd (8 draws, exposure ×50)"]  # fmt: skip
    assert [ax.get_title() for ax in axes[3:]] == titles  # every row titled
    assert "exposure 1.25" in fig.get_suptitle() and "sRGB" in fig.get_suptitle()
    assert "16-px" in fig.get_suptitle()


def test_without_sd_and_into_a_given_figure(make_rendering):
    r = make_rendering(with_sd=False)
    assert list(sphere_titles(r)) == ["measured", "model"]
    target = Figure()
    assert plot_spheres(r, fig=target) is target
    assert len(panels(target)) == 2 * 2


def test_no_label_is_clipped(make_rendering):
    fig = plot_spheres(make_rendering(with_sd=False))  # two columns: the narrowest figure
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    texts = [fig._suptitle] + [ax.title for ax in fig.axes] + [ax.yaxis.label for ax in fig.axes]
    for t in texts:
        box = t.get_window_extent(renderer)
        assert 0 <= box.x0 and box.x1 <= fig.bbox.width and box.y1 <= fig.bbox.height, t
