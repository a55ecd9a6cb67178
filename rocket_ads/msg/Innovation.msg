# One measurement processed by the estimator (topic ads/record/innovation).
std_msgs/Header header      # stamp = the measurement's stamp (UTC)
uint8 TAM = 0
uint8 DSS = 1
uint8 sensor                # TAM or DSS
uint32 step                 # filter step index at which it was processed
float64[] nu                # innovation z - h(x-) (3 for TAM [nT], 1 for DSS [px])
float64[] s                 # innovation covariance S, row-major (9 or 1 elements)
float64 nis                 # nu^T S^-1 nu
bool used                   # false when rejected by the gate
