network: {file: ../networks/line_negative_length.json}
duration_s: 10
