"""Synthetic data with ground truth: CSG parts (:mod:`.scenes`), parts with a free-form supershape body
(:mod:`.freeform_parts`) and scanner-like clouds of any of them (:mod:`.scanner`)."""
