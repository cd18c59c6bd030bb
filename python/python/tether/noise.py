"""Noise models, named as GTSAM's ``noiseModel``: each carries the information matrix
``Ω = Σ⁻¹`` that tether's factors take (and, for :class:`Robust`, a kernel).

>>> from tether import noise
>>> noise.Diagonal.sigmas([0.1, 0.2]).information
array([[100.,   0.],
       [  0.,  25.]])
"""

import numpy as np

__all__ = ["Gaussian", "Diagonal", "Isotropic", "Robust"]


def _vector(values, name):
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 1 or v.size == 0:
        raise ValueError(f"`{name}`: expected a non-empty 1-D sequence, got shape {v.shape}")
    if not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ValueError(f"`{name}`: every entry must be finite and > 0, got {v}")
    return v


class Gaussian:
    """A full Gaussian model, from its information or its covariance matrix."""

    def __init__(self, information):
        self.information = np.array(information, dtype=np.float64)

    @staticmethod
    def information_matrix(information):
        """The model of information matrix ``Ω`` (GTSAM's ``Gaussian.Information``)."""
        return Gaussian(information)

    @staticmethod
    def covariance(covariance):
        """The model of covariance ``Σ``: ``Ω = Σ⁻¹`` (GTSAM's ``Gaussian.Covariance``)."""
        sigma = np.asarray(covariance, dtype=np.float64)
        if sigma.ndim != 2 or sigma.shape[0] != sigma.shape[1]:
            raise ValueError(f"`covariance`: expected a square matrix, got shape {sigma.shape}")
        try:
            np.linalg.cholesky(sigma)
        except np.linalg.LinAlgError:
            raise ValueError("`covariance`: not positive definite") from None
        return Gaussian(np.linalg.inv(sigma))

    @property
    def dim(self):
        return self.information.shape[0]

    def __repr__(self):
        return f"{type(self).__name__}(dim={self.dim})"


class Diagonal(Gaussian):
    """Independent coordinates: ``Ω = diag(1/σ²)``."""

    @staticmethod
    def sigmas(sigmas):
        return Diagonal(np.diag(1.0 / _vector(sigmas, "sigmas") ** 2))

    @staticmethod
    def variances(variances):
        return Diagonal(np.diag(1.0 / _vector(variances, "variances")))

    @staticmethod
    def precisions(precisions):
        return Diagonal(np.diag(_vector(precisions, "precisions")))


class Isotropic(Diagonal):
    """The same ``σ`` on every coordinate."""

    @staticmethod
    def sigma(dim, sigma):
        return Isotropic(np.eye(int(dim)) / _vector([sigma], "sigma")[0] ** 2)


class Robust:
    """A base model under a robust kernel: ``"huber:1.345"``, ``"cauchy"``, ``"tukey"``,
    ``"geman-mcclure"``, ``"dcs:1"`` (tether's kernel names; the width after the colon)."""

    def __init__(self, kernel, base):
        if not isinstance(kernel, str):
            raise TypeError(f"`kernel`: expected a string such as 'huber:1.345', got {type(kernel).__name__}")
        self.kernel = kernel
        self.base = base
        self.information = base.information

    @staticmethod
    def create(kernel, base):
        """GTSAM's ``Robust.Create(kernel, base)``."""
        return Robust(kernel, base)

    def __repr__(self):
        return f"Robust({self.kernel!r}, {self.base!r})"
