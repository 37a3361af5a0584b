"""Small helpers with no PnS knowledge, shared by every layer above the core: atomic writes, caches, counts."""
