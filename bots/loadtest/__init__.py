"""``dfactory loadtest``: the whole factory under load, and a ledger of what each bot did."""
