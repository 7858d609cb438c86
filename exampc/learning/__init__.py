"""Learning and explaining: approximate NMPC, KPI monitors, symbolic formulas, SHAP.

Pure arrays in, arrays out; no database, web or jobs here.
"""
