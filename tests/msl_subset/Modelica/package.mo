within ;
package Modelica
  "The few classes of the Modelica Standard Library 4.0.0 that modelica/ReflearnStage uses, declared as
   the MSL declares them, so that rumoca (which ships no MSL) can compile the library. A Modelica tool
   uses its own MSL instead: never put this folder on its library path."
  package Blocks
    package Interfaces
      connector RealInput = input Real "'input Real' as connector";
      connector RealOutput = output Real "'output Real' as connector";
    end Interfaces;
  end Blocks;
  package Units
    package SI
      type Time = Real(final quantity = "Time", final unit = "s");
      type Frequency = Real(final quantity = "Frequency", final unit = "Hz");
      type Angle = Real(final quantity = "Angle", final unit = "rad", displayUnit = "deg");
      type AngularFrequency = Real(final quantity = "AngularFrequency", final unit = "rad/s");
      type Voltage = Real(final quantity = "ElectricPotential", final unit = "V");
    end SI;
  end Units;
  package Constants
    final constant Real pi = 2*asin(1.0);
  end Constants;
  annotation(version = "4.0.0");
end Modelica;
