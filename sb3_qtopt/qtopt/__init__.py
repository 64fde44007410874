from sb3_qtopt.qtopt.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, QTOptPolicy
from sb3_qtopt.qtopt.qtopt import QTOpt

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy", "QTOpt", "QTOptPolicy"]
