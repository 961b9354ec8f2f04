"""Save and load a fitted `ProMP` (.npz: the constructor's configuration and the fitted state as
JSON, the fitted arrays as arrays). Version 2 files carry the calibrated observation model of
inference; version 1 files (written before the calibration) still load, with inference on the
EM's own values."""

from __future__ import annotations

import json
import os
import zipfile

import numpy as np

from handover_sim._io import atomic_path
from handover_sim.errors import FileFormatError, NotFittedError
from handover_sim.promp.learn import EM_KAPPA
from handover_sim.promp.phase import phase_from_dict

__all__ = ["save", "load", "FILE_FORMAT", "FILE_VERSION"]

FILE_FORMAT = "handover_sim.promp.ProMP"
FILE_VERSION = 2  # 2: the calibrated observation model of inference; version 1 files still load

# the fitted arrays every file has; version 2 adds the observation model of inference
ARRAYS = ("mu_w_", "Sigma_w_", "noise_var_", "mu_alpha_", "Sigma_alpha_", "alphas_", "durations_",
           "cov_prior_target_")
ARRAYS_V2 = ("predict_noise_var_", "Sigma_w_predict_", "mu_w_predict_")


def save(model, path) -> None:
    """Write a fitted `ProMP` to an .npz file (atomic: temporary name, then rename)."""
    if not model.is_fitted:
        raise NotFittedError("this ProMP is not fitted yet; call fit(demos, dt) or ProMP.load(path)")
    config = {
        "n_dofs": model.n_dofs, "n_basis": model.n_basis, "basis_width": model.basis_width,
        "phase": model.phase_.to_dict(),
        "noise_var": None if model.noise_var is None else [float(v) for v in model.noise_var],
        "cov_prior": model.cov_prior, "noise_floor": model.noise_floor, "ridge": model.ridge,
        "n_phase_samples": model.n_phase_samples, "alpha_init_spread": model.alpha_init_spread,
        "phase_proposal": model.phase_proposal, "phase_proposal_scale": model.phase_proposal_scale,
        "phase_sampling": model.phase_sampling,
    }
    fitted = {"log_likelihood_history_": model.log_likelihood_history_,
              "data_log_likelihood_history_": model.data_log_likelihood_history_,
              "n_iter_": model.n_iter_, "converged_": model.converged_, "dt_": model.dt_,
              "method_": model.method_, "cov_prior_": model.cov_prior_,
              "prior_strength_": model.prior_strength_, "phase_sampling_": model.phase_sampling_,
              "calibration_": model.calibration_}
    arrays = {k: getattr(model, k) for k in ARRAYS + ARRAYS_V2}
    arrays["predict_var_scale_"] = model.predict_var_scale_
    if model.weight_scatter_ is not None:
        arrays["weight_scatter_"] = model.weight_scatter_
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, format=np.array(FILE_FORMAT), version=np.array(FILE_VERSION),
                 config=np.array(json.dumps(config)), fitted=np.array(json.dumps(fitted)),
                 **arrays)


def load(cls, path):
    """Read a model written by `save` as an instance of ``cls`` (`ProMP`); a corrupt or foreign
    file raises FileFormatError."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileFormatError(f"no ProMP file at {path!r}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as e:
        raise FileFormatError(f"{path!r} is not a readable .npz file ({e})") from None
    if "format" not in data or str(data["format"]) != FILE_FORMAT:
        raise FileFormatError(f"{path!r} is not a ProMP file (expected format {FILE_FORMAT!r}, "
                              f"got {str(data['format']) if 'format' in data else 'none'!r})")
    version = int(data["version"]) if "version" in data else -1
    if version not in (1, FILE_VERSION):
        raise FileFormatError(f"{path!r} has ProMP file version {version}; this code reads 1 and {FILE_VERSION}")
    need = ARRAYS + (ARRAYS_V2[:2] if version >= 2 else ())
    missing = [k for k in ("config", "fitted", *need) if k not in data]
    if missing:
        raise FileFormatError(f"{path!r} lacks entries {missing}")
    try:
        cfg = json.loads(str(data["config"]))
        fit = json.loads(str(data["fitted"]))
        m = cls(cfg["n_dofs"], n_basis=cfg["n_basis"], phase=phase_from_dict(cfg["phase"]),
                basis_width=cfg["basis_width"], noise_var=cfg["noise_var"],
                cov_prior=cfg["cov_prior"], noise_floor=cfg["noise_floor"], ridge=cfg["ridge"],
                n_phase_samples=cfg["n_phase_samples"], alpha_init_spread=cfg["alpha_init_spread"],
                phase_proposal=cfg["phase_proposal"], phase_proposal_scale=cfg["phase_proposal_scale"],
                phase_sampling=cfg.get("phase_sampling", "auto"))
        D, N = m.n_dofs, m.n_basis
        P = m.phase_.n_params
        shapes = {"mu_w_": (D * N,), "Sigma_w_": (D * N, D * N), "noise_var_": (D,),
                  "mu_alpha_": (P,), "Sigma_alpha_": (P, P), "cov_prior_target_": (D,),
                  "predict_noise_var_": (D,), "Sigma_w_predict_": (D * N, D * N),
                  "weight_scatter_": (D * N, D * N), "mu_w_predict_": (D * N,), "predict_var_scale_": (D,)}
        opt = tuple(k for k in ("weight_scatter_", "mu_w_predict_", "predict_var_scale_")
                    if version >= 2 and k in data)
        for k in need + opt:
            a = np.asarray(data[k], dtype=float)
            if k in shapes and a.shape != shapes[k]:
                raise FileFormatError(f"{path!r}: {k} has shape {a.shape}, expected {shapes[k]}")
            if not np.all(np.isfinite(a)):
                raise FileFormatError(f"{path!r}: {k} has non-finite entries")
            setattr(m, k, a)
        m.log_likelihood_history_ = [float(v) for v in fit["log_likelihood_history_"]]
        m.data_log_likelihood_history_ = [float(v) for v in fit["data_log_likelihood_history_"]]
        m.n_iter_ = int(fit["n_iter_"])
        m.converged_ = bool(fit["converged_"])
        m.dt_ = float(fit["dt_"])
        m.method_ = str(fit["method_"])
        if version == 1:  # written before calibration: inference used the EM's values
            m.predict_noise_var_ = m.noise_var_.copy()
            m.Sigma_w_predict_ = m.Sigma_w_
            m.cov_prior_ = EM_KAPPA if m.cov_prior is None else m.cov_prior
            m.prior_strength_ = None
            m.phase_sampling_ = "prior" if m.phase_sampling == "auto" else m.phase_sampling
            m.calibration_ = None
        else:
            m.cov_prior_ = float(fit["cov_prior_"])
            m.prior_strength_ = None if fit["prior_strength_"] is None else float(fit["prior_strength_"])
            m.phase_sampling_ = str(fit["phase_sampling_"])
            if m.phase_sampling_ not in ("grid", "prior"):
                raise FileFormatError(f"{path!r}: phase_sampling_ {m.phase_sampling_!r} is not grid or prior")
            m.calibration_ = fit["calibration_"]
        if "weight_scatter_" not in opt:
            m.weight_scatter_ = None
        if "mu_w_predict_" not in opt:  # version 1, or 2 before the refit under the calibrated noise
            m.mu_w_predict_ = m.mu_w_
        if "predict_var_scale_" not in opt:  # written before the band's calibration existed
            m.predict_var_scale_ = np.ones(D)
        elif np.any(m.predict_var_scale_ <= 0):
            raise FileFormatError(f"{path!r}: predict_var_scale_ must be > 0, got {m.predict_var_scale_}")
    except FileFormatError:
        raise
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as e:
        raise FileFormatError(f"{path!r} has a malformed ProMP record ({type(e).__name__}: {e})") from None
    return m
