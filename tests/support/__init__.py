"""Helpers shared by the tests (no tests here): CLI subprocess runner, fake unit, synthetic
sensor model, golden-vector cases."""
