"""Controller side of cabin heating: identified models (T_ain regression, blower airflow map),
heating controllers (constant baseline, eco-heating MPC). Never imports the plant's physics."""
