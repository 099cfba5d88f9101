"""Point-cloud operators for PointNet++ in pure torch: sampling, neighbourhood queries, grouping."""
from .grouping import ball_query, group, index_points, knn, square_distance
from .sampling import farthest_point_sample

__all__ = ["farthest_point_sample", "ball_query", "knn", "index_points", "group", "square_distance"]
