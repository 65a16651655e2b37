"""Embedding trees in the Poincare ball: a worked example of hypgeo beside geoopt and a Euclidean baseline.

``trees`` generates the trees and their path distances, ``metrics`` scores an embedding (mean average precision,
distortion), ``embed`` trains one embedding, ``report`` runs the comparison and writes a markdown table.
"""
