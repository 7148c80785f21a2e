"""The optimal-control dataset: the OCP, sampling plans, generation."""
