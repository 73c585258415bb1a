"""Data association shared by the EKF and the factor graph.

- :mod:`._model`: the measurement model (predicted bearing and range, Jacobians, residuals).
- :mod:`._triangulation`: landmark points from sightings at fixed poses, the drift of dead reckoning.
- :mod:`._params`: :class:`AssociationParams` (with :class:`GateParams`, :class:`CandidateParams`) and the
  association noise of an observation.
- :mod:`._gating`: chi-square gates and the one-to-one assignment of a frame to the map.
- :mod:`._candidates`: candidate tracks (tentative landmarks) and their promotion tests.
- :mod:`._associator`: :class:`Associator`, the per-frame association of a back end.
- :mod:`._joint_compatibility`: the joint compatibility of (old, new) landmark pairs at a batch optimum
  (the factor graph's loop closure at the end of a run).
"""

from slam.association._associator import AssociationResult, Associator, NewLandmark
from slam.association._candidates import Candidate, CandidateTracks
from slam.association._gating import assign_to_map, gate_pair, gateable, nearest_neighbours
from slam.association._joint_compatibility import landmark_pairs_jcbb
from slam.association._model import chi2_ppf, predict_observation, wrap_angle
from slam.association._params import AssociationParams, CandidateParams, GateParams, association_noise
from slam.association._triangulation import DriftModel, Ray, triangulate

__all__ = ["AssociationParams", "Associator", "AssociationResult", "Candidate", "CandidateParams", "CandidateTracks",
           "DriftModel", "GateParams", "NewLandmark", "Ray", "assign_to_map", "association_noise", "chi2_ppf",
           "gate_pair", "gateable", "landmark_pairs_jcbb", "nearest_neighbours", "predict_observation", "triangulate",
           "wrap_angle"]
