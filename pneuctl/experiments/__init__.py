"""Scripted SIL experiments: scenarios, `pneuctl sim`, metrics, figures, the open-loop demo."""
