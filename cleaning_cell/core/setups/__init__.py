"""Setup planning (§IV-V): setup space, sampling, cost model, B&B search, MILP."""
