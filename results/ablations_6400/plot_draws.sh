# Table 3 at equal budget as draws (each dot one training run of the recipe): results/ablations_6400/draws.png
R=results
python scripts/plot_draws.py --out $R/ablations_6400/draws.png \
  "WoI=$R/episodes_1000/results_woi.json" "WoI=$R/from_wo_vlm/episodes1000_woi_reseed1_6400.json" \
  "WoI=$R/from_wo_vlm/episodes1000_woi_reseed2_6400.json" "WoI=$R/from_wo_vlm/episodes1000_woi_reseed2_s28_6400.json" \
  "w/o VLM=$R/from_wo_vlm/episodes1000_wo_vlm_6400.json" "w/o VLM=$R/from_wo_vlm/episodes1000_wo_vlm_reseed1_6400.json" \
  "w/o VLM=$R/from_wo_vlm/episodes1000_wo_vlm_reseed2_6400.json" \
  "w/o estimator=$R/ablations_6400/episodes1000_wo_estimator_6400.json" \
  "w/o estimator=$R/ablations_6400/episodes1000_wo_estimator_6400_reseed1.json" \
  "w/o estimator=$R/ablations_6400/episodes1000_wo_estimator_6400_reseed2.json" \
  "w/o both=$R/ablations_6400/episodes1000_wo_both_6400.json" \
  "w/o both=$R/ablations_6400/episodes1000_wo_both_6400_reseed1.json" \
  "w/o both=$R/ablations_6400/episodes1000_wo_both_6400_reseed2.json" \
  "WoI_1D-CNN=$R/ablations_6400/episodes1000_woi_1dcnn_6400.json" \
  "WoI_1D-CNN=$R/ablations_6400/episodes1000_woi_1dcnn_6400_reseed1.json" \
  "WoI_1D-CNN=$R/ablations_6400/episodes1000_woi_1dcnn_6400_reseed2.json" \
  "WoI_LSTM=$R/ablations_6400/episodes1000_woi_lstm_6400.json" \
  "WoI_LSTM=$R/ablations_6400/episodes1000_woi_lstm_6400_reseed1.json" \
  "WoI_LSTM=$R/ablations_6400/episodes1000_woi_lstm_6400_reseed2.json" "$@"
