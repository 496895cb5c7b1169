//! sheet_sim: radiation/conduction/convection model of a thermoplastic sheet heated by an IR heater bank.
