network: {file: nowhere.json}
duration_s: 10
