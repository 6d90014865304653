<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="double_integrator" guid="{9b2e6d1a-7f3c-4e8b-b1d4-2a6c8e0f5d02}"
  description="Double integrator r'' = u_a (FMI 2.0 Model Exchange build of the same model.c: the importer integrates)"
  generationTool="quadrotor-hybrid plant_fmu (hand-written C)" variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="double_integrator_me" completedIntegratorStepNotNeeded="true"
    canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true"
    providesDirectionalDerivative="false">
    <SourceFiles>
      <File name="fmi2_cs.c"/>
      <File name="model.c"/>
    </SourceFiles>
  </ModelExchange>
  <UnitDefinitions>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="Calls that failed, and why"/>
    <Category name="logAll" description="Everything"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.005"/>
  <ModelVariables>
    <!-- 1 -->
    <ScalarVariable name="ax_cmd" valueReference="0" description="Commanded acceleration, x" causality="input" variability="continuous">
      <Real unit="m/s2" start="0"/>
    </ScalarVariable>
    <!-- 2 -->
    <ScalarVariable name="ay_cmd" valueReference="1" description="Commanded acceleration, y" causality="input" variability="continuous">
      <Real unit="m/s2" start="0"/>
    </ScalarVariable>
    <!-- 3 -->
    <ScalarVariable name="az_cmd" valueReference="2" description="Commanded acceleration, z" causality="input" variability="continuous">
      <Real unit="m/s2" start="0"/>
    </ScalarVariable>
    <!-- 4 -->
    <ScalarVariable name="x" valueReference="3" description="Position, x" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 5 -->
    <ScalarVariable name="y" valueReference="4" description="Position, y" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 6 -->
    <ScalarVariable name="z" valueReference="5" description="Position, z" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 7 -->
    <ScalarVariable name="vx" valueReference="6" description="Velocity, x" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 8 -->
    <ScalarVariable name="vy" valueReference="7" description="Velocity, y" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 9 -->
    <ScalarVariable name="vz" valueReference="8" description="Velocity, z" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 10 -->
    <ScalarVariable name="x0" valueReference="9" description="Initial position, x" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="0.0"/>
    </ScalarVariable>
    <!-- 11 -->
    <ScalarVariable name="y0" valueReference="10" description="Initial position, y" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="0.0"/>
    </ScalarVariable>
    <!-- 12 -->
    <ScalarVariable name="z0" valueReference="11" description="Initial position, z" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="0.0"/>
    </ScalarVariable>
    <!-- 13 -->
    <ScalarVariable name="vx0" valueReference="12" description="Initial velocity, x" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 14 -->
    <ScalarVariable name="vy0" valueReference="13" description="Initial velocity, y" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 15 -->
    <ScalarVariable name="vz0" valueReference="14" description="Initial velocity, z" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 16 -->
    <ScalarVariable name="der(x)" valueReference="6" description="Derivative (an alias of the variable it equals) of x" causality="local" variability="continuous">
      <Real unit="m/s" derivative="4"/>
    </ScalarVariable>
    <!-- 17 -->
    <ScalarVariable name="der(y)" valueReference="7" description="Derivative (an alias of the variable it equals) of y" causality="local" variability="continuous">
      <Real unit="m/s" derivative="5"/>
    </ScalarVariable>
    <!-- 18 -->
    <ScalarVariable name="der(z)" valueReference="8" description="Derivative (an alias of the variable it equals) of z" causality="local" variability="continuous">
      <Real unit="m/s" derivative="6"/>
    </ScalarVariable>
    <!-- 19 -->
    <ScalarVariable name="der(vx)" valueReference="0" description="Derivative (an alias of the variable it equals) of vx" causality="local" variability="continuous">
      <Real unit="m/s2" derivative="7"/>
    </ScalarVariable>
    <!-- 20 -->
    <ScalarVariable name="der(vy)" valueReference="1" description="Derivative (an alias of the variable it equals) of vy" causality="local" variability="continuous">
      <Real unit="m/s2" derivative="8"/>
    </ScalarVariable>
    <!-- 21 -->
    <ScalarVariable name="der(vz)" valueReference="2" description="Derivative (an alias of the variable it equals) of vz" causality="local" variability="continuous">
      <Real unit="m/s2" derivative="9"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="4"/>
      <Unknown index="5"/>
      <Unknown index="6"/>
      <Unknown index="7"/>
      <Unknown index="8"/>
      <Unknown index="9"/>
    </Outputs>
    <Derivatives>
      <Unknown index="16"/>
      <Unknown index="17"/>
      <Unknown index="18"/>
      <Unknown index="19"/>
      <Unknown index="20"/>
      <Unknown index="21"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="4"/>
      <Unknown index="5"/>
      <Unknown index="6"/>
      <Unknown index="7"/>
      <Unknown index="8"/>
      <Unknown index="9"/>
      <Unknown index="16"/>
      <Unknown index="17"/>
      <Unknown index="18"/>
      <Unknown index="19"/>
      <Unknown index="20"/>
      <Unknown index="21"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
