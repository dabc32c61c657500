"""The BN and what it is built from: nodes, rules, validation, evaluation, memo tables, traces and audits."""
