"""Scenario families: a name that stands for several committed scenarios, one drawn per episode.
Its own module (no imports) so that both the spec reader's errors and the catalog know them."""

D_CROSS_LIST_M = (4, 8, 12, 25, 30, 40)  # [m] paper's double-crossing spacings
D_BETWEEN_M = (6, 18, 35)  # [m] spacings between the paper's: an out-of-distribution test set
FAMILIES = {
    "double": tuple(f"double_d{d}" for d in D_CROSS_LIST_M),
    "double_between": tuple(f"double_d{d}" for d in D_BETWEEN_M),
}
